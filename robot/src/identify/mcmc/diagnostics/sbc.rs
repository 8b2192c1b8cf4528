//! Simulation-based calibration (Talts, Betancourt, Simpson, Vehtari & Gelman 2018): the
//! rank of the true value among thinned posterior draws, and Pearson's chi-square test that
//! the ranks are uniform.

use super::special::chi_square_survival;
use crate::identify::mcmc::McmcError;

/// Result of Pearson's chi-square test of uniformity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChiSquareTest {
    /// Pearson's statistic Σ (observed − expected)² / expected.
    pub statistic: f64,
    /// Degrees of freedom, the number of bins minus one.
    pub degrees_of_freedom: usize,
    /// Upper-tail probability of the statistic under the chi-square law.
    pub p_value: f64,
}

/// Rank of `true_value` among `thinned_count` evenly spaced draws of
/// `posterior_draws`: the number of those draws strictly below it, in
/// `0..=thinned_count` (Talts et al. 2018). Draw `i` of the thinned set is
/// `posterior_draws[i · n / thinned_count]`.
pub fn sbc_rank(
    true_value: f64,
    posterior_draws: &[f64],
    thinned_count: usize,
) -> Result<usize, McmcError> {
    let n = posterior_draws.len();
    if thinned_count == 0 || thinned_count > n {
        return Err(McmcError::InvalidArgument(
            "the thinned count must be between 1 and the number of draws",
        ));
    }
    if !true_value.is_finite() || posterior_draws.iter().any(|v| !v.is_finite()) {
        return Err(McmcError::NonFinite("the SBC inputs"));
    }
    Ok((0..thinned_count)
        .map(|i| posterior_draws[i * n / thinned_count])
        .filter(|&draw| draw < true_value)
        .count())
}

/// Pearson chi-square test that SBC ranks in `0..=max_rank` are uniform,
/// with the `max_rank + 1` possible ranks grouped into `bins` bins (rank `r`
/// goes to bin ⌊r · bins / (max_rank + 1)⌋). Expected counts are exact when
/// the bins hold unequal numbers of ranks; Talts et al. recommend choosing
/// `max_rank + 1` divisible by `bins`.
pub fn sbc_uniformity_test(
    ranks: &[usize],
    max_rank: usize,
    bins: usize,
) -> Result<ChiSquareTest, McmcError> {
    let possible_ranks = max_rank + 1;
    if bins < 2 || bins > possible_ranks {
        return Err(McmcError::InvalidArgument(
            "the number of bins must be between 2 and max_rank + 1",
        ));
    }
    if ranks.is_empty() {
        return Err(McmcError::InvalidArgument("no ranks were given"));
    }
    if ranks.iter().any(|&rank| rank > max_rank) {
        return Err(McmcError::InvalidArgument("a rank exceeds max_rank"));
    }
    let bin_of = |rank: usize| rank * bins / possible_ranks;
    let mut observed = vec![0usize; bins];
    for &rank in ranks {
        observed[bin_of(rank)] += 1;
    }
    let mut ranks_per_bin = vec![0usize; bins];
    for rank in 0..possible_ranks {
        ranks_per_bin[bin_of(rank)] += 1;
    }
    let total = ranks.len() as f64;
    let statistic = observed
        .iter()
        .zip(&ranks_per_bin)
        .map(|(&count, &width)| {
            let expected = total * width as f64 / possible_ranks as f64;
            (count as f64 - expected).powi(2) / expected
        })
        .sum();
    let degrees_of_freedom = bins - 1;
    Ok(ChiSquareTest {
        statistic,
        degrees_of_freedom,
        p_value: chi_square_survival(statistic, degrees_of_freedom as f64),
    })
}
