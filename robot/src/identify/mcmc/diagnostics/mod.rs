//! Convergence diagnostics, posterior summaries and simulation-based calibration.
//!
//! R-hat, the ESS and τ share the splitting, rank normalisation and autocovariance helpers
//! here; the simulation-based calibration is in `sbc`, and the special functions the normal
//! scores and the SBC test use are in `special`.
//!
//! - R-hat and effective sample sizes follow Vehtari, Gelman, Simpson,
//!   Carpenter & Bürkner (2021), "Rank-normalization, folding, and
//!   localization: an improved R-hat for assessing convergence of MCMC",
//!   Bayesian Analysis 16(2), as implemented in the `posterior` R package and
//!   ArviZ: chains are split in half, draws are rank-normalised with Blom's
//!   normal scores Φ⁻¹((r − 3/8)/(S + 1/4)), R-hat is the larger of the bulk
//!   value and the value on draws folded about the median, and the ESS uses
//!   Geyer's initial monotone sequence on autocorrelations combined over
//!   chains as in Stan.
//! - The integrated autocorrelation time uses Sokal's adaptive window with
//!   c = 5 on the chain-averaged autocorrelation function, as emcee's
//!   `integrated_time`.
//! - Simulation-based calibration follows Talts, Betancourt, Simpson, Vehtari
//!   & Gelman (2018), "Validating Bayesian inference algorithms with
//!   simulation-based calibration", arXiv:1804.06788.
//!
//! Functions taking `traces: &[Vec<f64>]` expect one trace of a single
//! parameter per chain, all of the same length.

mod sbc;
mod special;

pub use sbc::{ChiSquareTest, sbc_rank, sbc_uniformity_test};
pub use special::{chi_square_survival, inverse_normal_cdf, ln_gamma, regularized_upper_gamma};

use super::{Draws, McmcError};
use crate::stats::{self, quantile_of_sorted};
use nalgebra::{Complex, DMatrix};

/// Minimum number of draws per chain accepted by the R-hat and ESS functions,
/// so that every split half holds at least four draws.
pub const MIN_DRAWS_PER_CHAIN: usize = 8;

/// Sokal's window constant: the autocorrelation sum stops at the first lag
/// `M` with `M >= C · τ(M)`.
const SOKAL_WINDOW_CONSTANT: f64 = 5.0;

/// A chain must be at least this many integrated autocorrelation times long
/// for the estimate to be trusted (emcee's `tol`).
const IAT_RELIABLE_LENGTH: f64 = 50.0;

/// Convergence diagnostics of one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvergenceDiagnostics {
    /// Rank-normalised split R-hat, the maximum of the bulk and folded values.
    pub rhat: f64,
    /// Bulk effective sample size (rank-normalised split chains).
    pub ess_bulk: f64,
    /// Tail effective sample size: the smaller of the ESS of the 5 % and 95 %
    /// quantile indicators.
    pub ess_tail: f64,
    /// Effective sample size of the mean (split chains, no rank normalisation).
    pub ess_mean: f64,
    /// Monte-Carlo standard error of the mean, sd / √`ess_mean`.
    pub mcse_mean: f64,
}

/// Marginal summary of one parameter over the pooled draws of all chains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterSummary {
    /// Sample mean.
    pub mean: f64,
    /// Sample standard deviation (divisor n − 1).
    pub sd: f64,
    /// 2.5 % quantile.
    pub q025: f64,
    /// Median.
    pub median: f64,
    /// 97.5 % quantile.
    pub q975: f64,
}

/// Integrated autocorrelation time of one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegratedTime {
    /// Estimated integrated autocorrelation time τ = 1 + 2 Σ_{k=1}^{M} ρ(k).
    pub tau: f64,
    /// The window M chosen by Sokal's rule.
    pub window: usize,
    /// Whether each chain holds at least 50 τ draws, the length below which
    /// emcee reports the estimate as unreliable.
    pub reliable: bool,
}

/// Rank-normalised split R-hat of one parameter: max(bulk R-hat, R-hat of
/// the draws folded as |θ − median|). NaN when all draws are equal.
pub fn split_rhat(traces: &[Vec<f64>]) -> Result<f64, McmcError> {
    validate_traces(traces)?;
    if is_constant(traces) {
        return Ok(f64::NAN);
    }
    let split = split_chains(traces);
    let bulk = rhat_of_chains(&rank_normalise(&split));
    let tail = rhat_of_chains(&rank_normalise(&fold_about_median(&split)));
    Ok(bulk.max(tail))
}

/// Bulk effective sample size: the ESS of the rank-normalised split chains.
/// NaN when all draws are equal.
pub fn ess_bulk(traces: &[Vec<f64>]) -> Result<f64, McmcError> {
    validate_traces(traces)?;
    if is_constant(traces) {
        return Ok(f64::NAN);
    }
    Ok(ess_of_chains(&rank_normalise(&split_chains(traces))))
}

/// Tail effective sample size: the smaller of the ESS of the indicators
/// θ ≤ q₀.₀₅ and θ ≤ q₀.₉₅ on split chains. NaN when all draws are equal.
pub fn ess_tail(traces: &[Vec<f64>]) -> Result<f64, McmcError> {
    validate_traces(traces)?;
    if is_constant(traces) {
        return Ok(f64::NAN);
    }
    let lower = ess_of_quantile_indicator(traces, 0.05);
    let upper = ess_of_quantile_indicator(traces, 0.95);
    Ok(if lower.is_nan() || upper.is_nan() {
        f64::NAN
    } else {
        lower.min(upper)
    })
}

/// Effective sample size of the mean: the ESS of the split chains without
/// rank normalisation. NaN when all draws are equal.
pub fn ess_mean(traces: &[Vec<f64>]) -> Result<f64, McmcError> {
    validate_traces(traces)?;
    if is_constant(traces) {
        return Ok(f64::NAN);
    }
    Ok(ess_of_chains(&split_chains(traces)))
}

/// R-hat, bulk and tail ESS, ESS of the mean and MCSE of the mean for every parameter.
pub fn convergence(draws: &Draws) -> Result<Vec<ConvergenceDiagnostics>, McmcError> {
    (0..draws.dim())
        .map(|parameter| {
            let traces = parameter_traces(draws, parameter)?;
            let ess_mean = ess_mean(&traces)?;
            let sd = pooled_mean_sd(&traces).1;
            Ok(ConvergenceDiagnostics {
                rhat: split_rhat(&traces)?,
                ess_bulk: ess_bulk(&traces)?,
                ess_tail: ess_tail(&traces)?,
                ess_mean,
                mcse_mean: sd / ess_mean.sqrt(),
            })
        })
        .collect()
}

/// Classic split R-hat (Gelman et al., Bayesian Data Analysis, 3rd ed.,
/// without rank normalisation) of the latest half of each chain, maximised
/// over parameters: the cheap O(n·d) value reported in [`super::Progress`].
///
/// Returns `None` while the latest half holds fewer than four draws per
/// chain. A parameter with zero within-chain variance gives +∞ (chains
/// stuck at different values) or NaN (all draws equal), and NaN is
/// returned as soon as one parameter gives NaN.
pub fn progress_split_rhat(draws: &Draws) -> Option<f64> {
    let n = draws.n_draws();
    let half_start = n / 2;
    if n - half_start < 4 {
        return None;
    }
    let recent = draws.after(half_start);
    let mut worst = f64::NEG_INFINITY;
    for parameter in 0..draws.dim() {
        let traces = recent.parameter_traces(parameter)?;
        let rhat = rhat_of_chains(&split_chains(&traces));
        if rhat.is_nan() {
            return Some(f64::NAN);
        }
        worst = worst.max(rhat);
    }
    Some(worst)
}

/// Integrated autocorrelation time of one parameter by Sokal's adaptive
/// window (c = 5) on the autocorrelation function averaged over chains or
/// walkers, as emcee's `integrated_time`. NaN τ (and `reliable == false`)
/// when a chain is constant.
pub fn integrated_autocorr_time(traces: &[Vec<f64>]) -> Result<IntegratedTime, McmcError> {
    let n = validate_traces(traces)?;
    let mut mean_acf = vec![0.0; n];
    for trace in traces {
        let acov = autocovariance(trace);
        let variance = acov[0];
        for (mean, value) in mean_acf.iter_mut().zip(&acov) {
            *mean += value / variance;
        }
    }
    let chains = traces.len() as f64;
    let mut tau = 0.0;
    let mut window = n - 1;
    let mut running_sum = 0.0;
    for (lag, value) in mean_acf.iter().enumerate() {
        running_sum += value / chains;
        tau = 2.0 * running_sum - 1.0;
        if (lag as f64) >= SOKAL_WINDOW_CONSTANT * tau || tau.is_nan() {
            window = lag;
            break;
        }
    }
    Ok(IntegratedTime {
        tau,
        window,
        reliable: IAT_RELIABLE_LENGTH * tau <= n as f64,
    })
}

/// [`integrated_autocorr_time`] of every parameter.
pub fn integrated_autocorr_times(draws: &Draws) -> Result<Vec<IntegratedTime>, McmcError> {
    (0..draws.dim())
        .map(|parameter| integrated_autocorr_time(&parameter_traces(draws, parameter)?))
        .collect()
}

/// Mean, sd, 2.5 %, 50 % and 97.5 % quantiles of every parameter over the
/// pooled draws. Quantiles interpolate linearly between order statistics
/// (type 7 of Hyndman & Fan, the default of R and NumPy).
pub fn summarise(draws: &Draws) -> Result<Vec<ParameterSummary>, McmcError> {
    (0..draws.dim())
        .map(|parameter| {
            let traces = parameter_traces(draws, parameter)?;
            let mut pooled: Vec<f64> = traces.concat();
            if pooled.len() < 2 {
                return Err(McmcError::TooFewDraws {
                    required: 2,
                    found: pooled.len(),
                });
            }
            if pooled.iter().any(|v| !v.is_finite()) {
                return Err(McmcError::NonFinite("the draws"));
            }
            let (mean, sd) = pooled_mean_sd(&traces);
            stats::sort(&mut pooled);
            Ok(ParameterSummary {
                mean,
                sd,
                q025: quantile_of_sorted(&pooled, 0.025),
                median: quantile_of_sorted(&pooled, 0.5),
                q975: quantile_of_sorted(&pooled, 0.975),
            })
        })
        .collect()
}

/// Sample covariance matrix (divisor n − 1) of the pooled draws.
pub fn covariance_matrix(draws: &Draws) -> Result<DMatrix<f64>, McmcError> {
    let samples = draws.pooled_matrix();
    let n = samples.nrows();
    if n < 2 {
        return Err(McmcError::TooFewDraws {
            required: 2,
            found: n,
        });
    }
    if samples.iter().any(|v| !v.is_finite()) {
        return Err(McmcError::NonFinite("the draws"));
    }
    let mean = samples.row_mean();
    let mut centred = samples;
    for mut row in centred.row_iter_mut() {
        row -= &mean;
    }
    Ok(centred.transpose() * &centred / (n as f64 - 1.0))
}

/// Correlation matrix of the pooled draws; a parameter with zero variance
/// gives NaN in its row and column.
pub fn correlation_matrix(draws: &Draws) -> Result<DMatrix<f64>, McmcError> {
    let covariance = covariance_matrix(draws)?;
    let sd: Vec<f64> = covariance.diagonal().iter().map(|v| v.sqrt()).collect();
    Ok(DMatrix::from_fn(
        covariance.nrows(),
        covariance.ncols(),
        |i, j| {
            if i == j && sd[i] > 0.0 {
                1.0
            } else {
                covariance[(i, j)] / (sd[i] * sd[j])
            }
        },
    ))
}

/// Validates one-parameter traces and returns their common length.
fn validate_traces(traces: &[Vec<f64>]) -> Result<usize, McmcError> {
    let Some(first) = traces.first() else {
        return Err(McmcError::TooFewChains {
            required: 1,
            found: 0,
        });
    };
    let n = first.len();
    if traces.iter().any(|trace| trace.len() != n) {
        return Err(McmcError::UnequalChainLengths);
    }
    if n < MIN_DRAWS_PER_CHAIN {
        return Err(McmcError::TooFewDraws {
            required: MIN_DRAWS_PER_CHAIN,
            found: n,
        });
    }
    if traces.iter().flatten().any(|v| !v.is_finite()) {
        return Err(McmcError::NonFinite("the draws"));
    }
    Ok(n)
}

/// The traces of one parameter of `draws`.
fn parameter_traces(draws: &Draws, parameter: usize) -> Result<Vec<Vec<f64>>, McmcError> {
    draws
        .parameter_traces(parameter)
        .ok_or(McmcError::InvalidArgument("parameter index out of range"))
}

/// Whether all draws are equal to within the machine epsilon, in which case
/// R-hat and ESS are undefined (the `posterior` package returns NA).
fn is_constant(traces: &[Vec<f64>]) -> bool {
    let (min, max) = traces
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    (max - min).abs() < f64::EPSILON
}

/// Splits every chain into its first and second halves; with an odd length
/// the middle draw is dropped.
fn split_chains(traces: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut split = Vec::with_capacity(2 * traces.len());
    for trace in traces {
        let half = trace.len() / 2;
        split.push(trace[..half].to_vec());
        split.push(trace[trace.len() - half..].to_vec());
    }
    split
}

/// Replaces every draw by Blom's normal score Φ⁻¹((r − 3/8)/(S + 1/4)) of
/// its rank r among all S pooled draws, with tied draws sharing their
/// average rank.
fn rank_normalise(chains: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let pooled: Vec<f64> = chains.concat();
    let total = pooled.len();
    let mut order: Vec<usize> = (0..total).collect();
    order.sort_by(|&i, &j| pooled[i].total_cmp(&pooled[j]));
    let mut ranks = vec![0.0; total];
    let mut start = 0;
    while start < total {
        let mut end = start + 1;
        while end < total && pooled[order[end]] == pooled[order[start]] {
            end += 1;
        }
        // Positions start..end hold ranks start+1..=end; their average:
        let average_rank = (start + 1 + end) as f64 / 2.0;
        for &index in &order[start..end] {
            ranks[index] = average_rank;
        }
        start = end;
    }
    let denominator = total as f64 + 0.25;
    let mut scores = ranks
        .into_iter()
        .map(|rank| inverse_normal_cdf((rank - 0.375) / denominator));
    chains
        .iter()
        .map(|chain| scores.by_ref().take(chain.len()).collect())
        .collect()
}

/// |θ − median| with the median taken over all pooled draws.
fn fold_about_median(chains: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut pooled: Vec<f64> = chains.concat();
    stats::sort(&mut pooled);
    let median = quantile_of_sorted(&pooled, 0.5);
    chains
        .iter()
        .map(|chain| chain.iter().map(|v| (v - median).abs()).collect())
        .collect()
}

/// sqrt(((n − 1)/n · W + B/n) / W) for chains of equal length n, with W the
/// mean within-chain variance and B/n the variance of the chain means.
fn rhat_of_chains(chains: &[Vec<f64>]) -> f64 {
    let n = chains.first().map_or(0, Vec::len) as f64;
    let m = chains.len() as f64;
    let means: Vec<f64> = chains.iter().map(|c| c.iter().sum::<f64>() / n).collect();
    let within = chains
        .iter()
        .zip(&means)
        .map(|(chain, mean)| chain.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0))
        .sum::<f64>()
        / m;
    let grand_mean = means.iter().sum::<f64>() / m;
    let between_over_n = means.iter().map(|v| (v - grand_mean).powi(2)).sum::<f64>() / (m - 1.0);
    ((n - 1.0) / n + between_over_n / within).sqrt()
}

/// ESS of the draws of one parameter in several chains by Geyer's initial
/// monotone sequence on the chain-combined autocorrelations, with the
/// antithetic-case improvement and the cap ESS ≤ m·n·log₁₀(m·n) of Stan and
/// `posterior`.
fn ess_of_chains(chains: &[Vec<f64>]) -> f64 {
    let m = chains.len();
    let n = chains.first().map_or(0, Vec::len);
    let mut acov_means = vec![0.0; n];
    for chain in chains {
        for (mean, value) in acov_means.iter_mut().zip(autocovariance(chain)) {
            *mean += value / m as f64;
        }
    }
    let n_f = n as f64;
    let mean_var = acov_means[0] * n_f / (n_f - 1.0);
    let mut var_plus = mean_var * (n_f - 1.0) / n_f;
    if m > 1 {
        let chain_means: Vec<f64> = chains.iter().map(|c| c.iter().sum::<f64>() / n_f).collect();
        let grand_mean = chain_means.iter().sum::<f64>() / m as f64;
        var_plus += chain_means
            .iter()
            .map(|v| (v - grand_mean).powi(2))
            .sum::<f64>()
            / (m as f64 - 1.0);
    }
    let rho_at = |lag: usize| 1.0 - (mean_var - acov_means[lag]) / var_plus;

    // Geyer's initial positive sequence over pairs of lags (2t, 2t + 1).
    let mut rho = vec![0.0; n];
    let mut t = 0;
    let mut rho_even = 1.0;
    let mut rho_odd = rho_at(1);
    rho[0] = rho_even;
    rho[1] = rho_odd;
    while t + 5 < n && !(rho_even + rho_odd).is_nan() && rho_even + rho_odd > 0.0 {
        t += 2;
        rho_even = rho_at(t);
        rho_odd = rho_at(t + 1);
        if rho_even + rho_odd >= 0.0 {
            rho[t] = rho_even;
            rho[t + 1] = rho_odd;
        }
    }
    let max_t = t;
    if rho_even > 0.0 {
        rho[max_t] = rho_even;
    }
    // Geyer's initial monotone sequence.
    let mut t = 0;
    while t + 4 <= max_t {
        t += 2;
        let previous_pair = rho[t - 2] + rho[t - 1];
        if rho[t] + rho[t + 1] > previous_pair {
            rho[t] = previous_pair / 2.0;
            rho[t + 1] = rho[t];
        }
    }
    let total = (m * n) as f64;
    let tau = (-1.0 + 2.0 * rho[..max_t].iter().sum::<f64>() + rho[max_t]).max(1.0 / total.log10());
    total / tau
}

/// ESS of the indicator θ ≤ q_p on split chains, NaN if the indicator is constant.
fn ess_of_quantile_indicator(traces: &[Vec<f64>], p: f64) -> f64 {
    let mut pooled: Vec<f64> = traces.concat();
    stats::sort(&mut pooled);
    let threshold = quantile_of_sorted(&pooled, p);
    let indicators: Vec<Vec<f64>> = traces
        .iter()
        .map(|trace| {
            trace
                .iter()
                .map(|&v| if v <= threshold { 1.0 } else { 0.0 })
                .collect()
        })
        .collect();
    if is_constant(&indicators) {
        return f64::NAN;
    }
    ess_of_chains(&split_chains(&indicators))
}

/// Mean and sample standard deviation of all draws pooled over chains.
fn pooled_mean_sd(traces: &[Vec<f64>]) -> (f64, f64) {
    let count = traces.iter().map(Vec::len).sum::<usize>() as f64;
    let mean = traces.iter().flatten().sum::<f64>() / count;
    let sum_squares: f64 = traces.iter().flatten().map(|v| (v - mean).powi(2)).sum();
    (mean, (sum_squares / (count - 1.0)).sqrt())
}

/// Biased autocovariance γ(k) = (1/n) Σ_{t=0}^{n−1−k} (x_t − x̄)(x_{t+k} − x̄)
/// for k = 0..n, computed with a zero-padded FFT in O(n log n).
fn autocovariance(values: &[f64]) -> Vec<f64> {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n as f64;
    let size = (2 * n).next_power_of_two();
    let mut buffer: Vec<Complex<f64>> = values
        .iter()
        .map(|v| Complex::new(v - mean, 0.0))
        .chain(std::iter::repeat(Complex::new(0.0, 0.0)))
        .take(size)
        .collect();
    let plan = FftPlan::new(size);
    plan.transform(&mut buffer, false);
    for value in &mut buffer {
        *value = Complex::new(value.norm_sqr(), 0.0);
    }
    plan.transform(&mut buffer, true);
    let normalisation = size as f64 * n as f64;
    buffer
        .iter()
        .take(n)
        .map(|v| v.re / normalisation)
        .collect()
}

/// Iterative radix-2 Cooley–Tukey FFT for one power-of-two length, with a
/// precomputed twiddle table so that every factor is evaluated directly
/// rather than by an error-accumulating recurrence.
struct FftPlan {
    size: usize,
    /// exp(−2πik/size) for k in 0..size/2.
    twiddles: Vec<Complex<f64>>,
}

impl FftPlan {
    fn new(size: usize) -> Self {
        let twiddles = (0..size / 2)
            .map(|k| {
                let angle = -2.0 * std::f64::consts::PI * k as f64 / size as f64;
                Complex::new(angle.cos(), angle.sin())
            })
            .collect();
        Self { size, twiddles }
    }

    /// Unnormalised forward (`inverse == false`) or inverse DFT in place.
    fn transform(&self, buffer: &mut [Complex<f64>], inverse: bool) {
        let size = self.size;
        let mut j = 0;
        for i in 1..size {
            let mut bit = size >> 1;
            while j & bit != 0 {
                j ^= bit;
                bit >>= 1;
            }
            j |= bit;
            if i < j {
                buffer.swap(i, j);
            }
        }
        let mut length = 2;
        while length <= size {
            let stride = size / length;
            let half = length / 2;
            for start in (0..size).step_by(length) {
                for k in 0..half {
                    let twiddle = self.twiddles[k * stride];
                    let twiddle = if inverse { twiddle.conj() } else { twiddle };
                    let upper = buffer[start + k];
                    let lower = buffer[start + k + half] * twiddle;
                    buffer[start + k] = upper + lower;
                    buffer[start + k + half] = upper - lower;
                }
            }
            length <<= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    #![allow(
        clippy::excessive_precision,
        reason = "reference values are quoted to the digits of the high-precision computation"
    )]

    use super::*;
    use crate::identify::mcmc::seeded_rng;
    use rand::Rng;
    use rand_distr::StandardNormal;

    fn normal_chains(seed: u64, chains: usize, n: usize, means: &[f64]) -> Vec<Vec<f64>> {
        let mut rng = seeded_rng(seed, 0);
        (0..chains)
            .map(|c| {
                (0..n)
                    .map(|_| means[c % means.len()] + rng.sample::<f64, _>(StandardNormal))
                    .collect()
            })
            .collect()
    }

    fn ar1_chains(seed: u64, chains: usize, n: usize, rho: f64) -> Vec<Vec<f64>> {
        let mut rng = seeded_rng(seed, 0);
        let innovation_sd = (1.0 - rho * rho).sqrt();
        (0..chains)
            .map(|_| {
                let mut x: f64 = rng.sample(StandardNormal);
                (0..n)
                    .map(|_| {
                        x = rho * x + innovation_sd * rng.sample::<f64, _>(StandardNormal);
                        x
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn inverse_normal_cdf_matches_high_precision_values() {
        // Reference values computed in 60-digit arithmetic for the exact
        // binary value of each probability.
        let cases = [
            (0.975, 1.959_963_984_540_053_9),
            (0.025, -1.959_963_984_540_054_2),
            (0.5, 0.0),
            (0.1, -1.281_551_565_544_600_4),
            (0.3, -0.524_400_512_708_040_8),
            (0.42, -0.201_893_479_141_850_9),
            (0.43, -0.176_374_164_780_861_34),
            (0.999, 3.090_232_306_167_813_3),
            (0.001, -3.090_232_306_167_813_5),
            (0.999_999_9, 5.199_337_582_290_661),
            (1e-10, -6.361_340_902_404_056),
            (1e-20, -9.262_340_089_798_408),
            (1e-50, -14.933_337_534_788_49),
            (1e-300, -37.047_096_299_361_2),
        ];
        for (p, expected) in cases {
            let value = inverse_normal_cdf(p);
            assert!(
                (value - expected).abs() <= 1e-9 * expected.abs().max(1.0),
                "p = {p}: {value} vs {expected}"
            );
            assert!(
                (value - expected).abs() <= 1e-14 * expected.abs().max(1.0),
                "p = {p}: {value} vs {expected} (full precision)"
            );
        }
        assert!((inverse_normal_cdf(0.975) - 1.959_963_984_540_054).abs() < 1e-9);
    }

    #[test]
    fn inverse_normal_cdf_edges() {
        assert_eq!(inverse_normal_cdf(0.0), f64::NEG_INFINITY);
        assert_eq!(inverse_normal_cdf(1.0), f64::INFINITY);
        assert!(inverse_normal_cdf(-0.1).is_nan());
        assert!(inverse_normal_cdf(1.1).is_nan());
        assert!(inverse_normal_cdf(f64::NAN).is_nan());
        for p in [0.01, 0.2, 0.425, 0.075, 0.4999] {
            assert!((inverse_normal_cdf(p) + inverse_normal_cdf(1.0 - p)).abs() < 1e-13);
        }
    }

    #[test]
    fn ln_gamma_matches_high_precision_values() {
        let cases = [
            (0.5, 0.572_364_942_924_700_087_07),
            (1.0, 0.0),
            (1.5, -0.120_782_237_635_245_222_35),
            (3.7, 1.428_072_326_665_387_921_9),
            (5.0, 3.178_053_830_347_945_619_6),
            (10.3, 13.482_036_786_138_356_971),
            (100.0, 359.134_205_369_575_398_78),
            (0.001, 6.907_178_885_383_853_682_5),
        ];
        for (x, expected) in cases {
            let value = ln_gamma(x);
            assert!(
                (value - expected).abs() <= 1e-13 * expected.abs().max(1.0),
                "x = {x}: {value} vs {expected}"
            );
        }
        assert!(ln_gamma(0.0).is_nan());
        assert!(ln_gamma(-1.0).is_nan());
    }

    #[test]
    fn chi_square_survival_matches_high_precision_values() {
        let cases = [
            (3.841_458_820_694_124, 1.0, 0.05),
            (16.918_977_604_620_448, 9.0, 0.05),
            (10.0, 10.0, 0.440_493_285_065_212_41),
            (100.0, 50.0, 3.454_931_382_984_864e-5),
            (0.5, 3.0, 0.918_891_411_654_675_86),
            (1e-3, 2.0, 0.999_500_124_979_169_27),
            (30.0, 9.0, 4.387_217_709_794_795e-4),
            (200.0, 99.0, 8.193_911_891_422_111e-9),
        ];
        for (x, dof, expected) in cases {
            let value = chi_square_survival(x, dof);
            assert!(
                (value - expected).abs() <= 1e-12 * expected,
                "x = {x}, dof = {dof}: {value} vs {expected}"
            );
        }
        assert_eq!(chi_square_survival(0.0, 5.0), 1.0);
        assert_eq!(chi_square_survival(-1.0, 5.0), 1.0);
        assert!(chi_square_survival(1.0, 0.0).is_nan());
    }

    #[test]
    fn fft_autocovariance_matches_direct_sum() {
        let series: Vec<f64> = ar1_chains(3, 1, 37, 0.6).remove(0);
        let n = series.len();
        let mean = series.iter().sum::<f64>() / n as f64;
        let fast = autocovariance(&series);
        for (lag, value) in fast.iter().enumerate() {
            let direct: f64 = (0..n - lag)
                .map(|t| (series[t] - mean) * (series[t + lag] - mean))
                .sum::<f64>()
                / n as f64;
            assert!(
                (value - direct).abs() < 1e-12,
                "lag {lag}: {value} vs {direct}"
            );
        }
    }

    #[test]
    fn iid_chains_have_rhat_near_one_and_ess_near_n() {
        let chains = normal_chains(11, 4, 1000, &[0.0]);
        let total = 4000.0;
        let rhat = split_rhat(&chains).unwrap();
        assert!(rhat < 1.01 && rhat > 0.99, "rhat {rhat}");
        for (name, ess) in [
            ("bulk", ess_bulk(&chains).unwrap()),
            ("tail", ess_tail(&chains).unwrap()),
            ("mean", ess_mean(&chains).unwrap()),
        ] {
            assert!(ess > 0.8 * total && ess < 1.25 * total, "{name} ess {ess}");
        }
    }

    #[test]
    fn rhat_detects_chains_stuck_at_different_points() {
        let chains = normal_chains(12, 4, 1000, &[0.0, 2.0, 4.0, 6.0]);
        let rhat = split_rhat(&chains).unwrap();
        assert!(rhat > 1.5, "rhat {rhat}");
        let draws = Draws::from_chains(
            1,
            &chains
                .iter()
                .map(|c| c.iter().map(|&v| vec![v]).collect())
                .collect::<Vec<_>>(),
        )
        .unwrap();
        let progress = progress_split_rhat(&draws).unwrap();
        assert!(progress > 1.5, "progress rhat {progress}");
    }

    #[test]
    fn rhat_detects_a_drifting_chain_through_splitting() {
        // One chain whose second half sits elsewhere: only splitting the
        // chain exposes the drift.
        let mut chains = normal_chains(13, 4, 1000, &[0.0]);
        for (i, v) in chains[0].iter_mut().enumerate() {
            *v += if i < 500 { -1.5 } else { 1.5 };
        }
        assert!(split_rhat(&chains).unwrap() > 1.1);
    }

    #[test]
    fn tail_rhat_detects_a_scale_difference() {
        // Equal means, different spreads: the bulk value stays near one, the
        // folded one does not.
        let mut chains = normal_chains(14, 4, 2000, &[0.0]);
        for v in &mut chains[0] {
            *v *= 3.0;
        }
        let split = split_chains(&chains);
        let bulk = rhat_of_chains(&rank_normalise(&split));
        let rhat = split_rhat(&chains).unwrap();
        assert!(bulk < 1.05, "bulk {bulk}");
        assert!(rhat > 1.1, "rhat {rhat}");
    }

    #[test]
    fn ar1_integrated_time_and_ess_match_theory() {
        let rho = 0.9;
        let expected_tau = (1.0 + rho) / (1.0 - rho);
        let chains = ar1_chains(21, 4, 50_000, rho);
        let iat = integrated_autocorr_time(&chains).unwrap();
        assert!(
            (iat.tau - expected_tau).abs() < 0.15 * expected_tau,
            "tau {} vs {expected_tau}",
            iat.tau
        );
        assert!(iat.reliable);
        assert!(iat.window as f64 >= SOKAL_WINDOW_CONSTANT * iat.tau);
        let expected_ess = 200_000.0 / expected_tau;
        let ess = ess_mean(&chains).unwrap();
        assert!((ess - expected_ess).abs() < 0.2 * expected_ess, "ess {ess}");
        let short = ar1_chains(22, 1, 500, rho);
        assert!(!integrated_autocorr_time(&short).unwrap().reliable);
    }

    #[test]
    fn constant_draws_give_nan_diagnostics() {
        let chains = vec![vec![1.5; 20]; 4];
        assert!(split_rhat(&chains).unwrap().is_nan());
        assert!(ess_bulk(&chains).unwrap().is_nan());
        assert!(ess_tail(&chains).unwrap().is_nan());
        assert!(ess_mean(&chains).unwrap().is_nan());
    }

    #[test]
    fn malformed_traces_are_rejected() {
        assert_eq!(
            split_rhat(&[]),
            Err(McmcError::TooFewChains {
                required: 1,
                found: 0
            })
        );
        assert_eq!(
            split_rhat(&[vec![0.0; 10], vec![0.0; 9]]),
            Err(McmcError::UnequalChainLengths)
        );
        assert_eq!(
            ess_bulk(&[vec![0.0; 7]]),
            Err(McmcError::TooFewDraws {
                required: 8,
                found: 7
            })
        );
        let mut with_nan = vec![0.5; 10];
        with_nan[3] = f64::NAN;
        assert_eq!(
            ess_mean(&[with_nan]),
            Err(McmcError::NonFinite("the draws"))
        );
    }

    #[test]
    fn summaries_of_a_known_sample() {
        // Chain 0: 0..=99, chain 1: 100..=199 in one dimension; a second
        // parameter equal to −2 × the first.
        let chains: Vec<Vec<Vec<f64>>> = (0..2)
            .map(|c| {
                (0..100)
                    .map(|i| {
                        let v = (100 * c + i) as f64;
                        vec![v, -2.0 * v]
                    })
                    .collect()
            })
            .collect();
        let draws = Draws::from_chains(2, &chains).unwrap();
        let summary = summarise(&draws).unwrap();
        assert!((summary[0].mean - 99.5).abs() < 1e-12);
        let expected_sd = (200.0 * 201.0 / 12.0_f64).sqrt();
        assert!((summary[0].sd - expected_sd).abs() < 1e-9);
        assert!((summary[0].median - 99.5).abs() < 1e-12);
        assert!((summary[0].q025 - 0.025 * 199.0).abs() < 1e-12);
        assert!((summary[0].q975 - 0.975 * 199.0).abs() < 1e-12);
        assert!((summary[1].mean + 199.0).abs() < 1e-12);
        let correlation = correlation_matrix(&draws).unwrap();
        assert!((correlation[(0, 1)] + 1.0).abs() < 1e-12);
        assert!((correlation[(1, 0)] + 1.0).abs() < 1e-12);
        assert_eq!(correlation[(0, 0)], 1.0);
        let covariance = covariance_matrix(&draws).unwrap();
        assert!((covariance[(1, 1)] - 4.0 * expected_sd * expected_sd).abs() < 1e-6);
    }

    #[test]
    fn quantiles_interpolate_linearly() {
        let sorted = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(quantile_of_sorted(&sorted, 0.0), 1.0);
        assert_eq!(quantile_of_sorted(&sorted, 1.0), 8.0);
        assert!((quantile_of_sorted(&sorted, 0.5) - 3.0).abs() < 1e-15);
        assert!(quantile_of_sorted(&sorted, 1.5).is_nan());
        assert!(quantile_of_sorted(&[], 0.5).is_nan());
    }

    #[test]
    fn sbc_rank_counts_thinned_draws_below_the_truth() {
        let draws: Vec<f64> = (0..100).map(f64::from).collect();
        // Thinned set: 0, 10, …, 90.
        assert_eq!(sbc_rank(35.0, &draws, 10).unwrap(), 4);
        assert_eq!(sbc_rank(-1.0, &draws, 10).unwrap(), 0);
        assert_eq!(sbc_rank(1000.0, &draws, 10).unwrap(), 10);
        assert!(sbc_rank(0.0, &draws, 0).is_err());
        assert!(sbc_rank(0.0, &draws, 101).is_err());
    }

    #[test]
    fn sbc_uniformity_test_accepts_uniform_and_rejects_skewed_ranks() {
        let mut rng = seeded_rng(5, 0);
        let uniform: Vec<usize> = (0..400).map(|_| rng.random_range(0..=99)).collect();
        let test = sbc_uniformity_test(&uniform, 99, 10).unwrap();
        assert_eq!(test.degrees_of_freedom, 9);
        assert!(test.p_value > 0.01, "uniform p = {}", test.p_value);
        // Over-confident posterior: ranks pile up at both ends.
        let u_shaped: Vec<usize> = (0..400)
            .map(|_| {
                let r: usize = rng.random_range(0..=19);
                if rng.random::<bool>() { r } else { 99 - r }
            })
            .collect();
        let test = sbc_uniformity_test(&u_shaped, 99, 10).unwrap();
        assert!(test.p_value < 1e-6, "u-shaped p = {}", test.p_value);
        // Unequal bins: 7 possible ranks in 3 bins of widths 3, 2, 2.
        let exact: Vec<usize> = (0..7).collect();
        let test = sbc_uniformity_test(&exact, 6, 3).unwrap();
        assert!(test.statistic.abs() < 1e-12);
        assert!(sbc_uniformity_test(&exact, 6, 1).is_err());
        assert!(sbc_uniformity_test(&exact, 5, 3).is_err());
    }
}
