//! Order statistics of a sample: the crate's one home for medians and quantiles.
//!
//! Every function takes the sample sorted ascending by [`f64::total_cmp`] ([`sort`] does it),
//! so that it can be read without copying; none of them sorts or checks the order itself.
//! They differ in how a value between two order statistics is chosen, and each caller keeps
//! the rule it was written with, so that no figure moves:
//!
//! - [`quantile_of_sorted`]: linear interpolation between order statistics (Hyndman & Fan's
//!   type 7, R's and NumPy's default): the posterior summaries, the MCMC diagnostics, the
//!   predictive bands.
//! - [`median_of_sorted`]: the middle value, or the midpoint `(a + b) / 2` of the middle two.
//!   It equals `quantile_of_sorted(sorted, 0.5)` but for the last bit, which the two
//!   formulas round differently.
//! - [`upper_median_of_sorted`]: the middle value, or the upper of the middle two (an
//!   observed value, never a midpoint): the report's clock offsets and window lengths, the
//!   paper's median ISE.
//! - [`nearest_rank_of_sorted`]: the smallest value with at least a fraction `q` of the
//!   sample at or below it (an observed value): the report's latency percentiles.
//!
//! NaN: an empty sample gives NaN, and so does a fraction outside [0, 1] (but for
//! [`nearest_rank_of_sorted`], whose rank is clamped into the sample). A NaN in the sample
//! is not skipped: [`f64::total_cmp`] sorts a positive NaN above +∞ and a negative one below
//! −∞, so it is returned where its rank falls, and an interpolation that involves it is NaN.
//! Callers that must not see one filter the sample first.

/// Sorts `values` ascending by [`f64::total_cmp`], the order every function here expects.
pub fn sort(values: &mut [f64]) {
    values.sort_by(f64::total_cmp);
}

/// Quantile `p` of an ascending slice by linear interpolation between order
/// statistics (type 7 of Hyndman & Fan). NaN for an empty slice or `p`
/// outside [0, 1].
pub fn quantile_of_sorted(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() || !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    let position = p * (sorted.len() - 1) as f64;
    let below = position.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    let fraction = position - below as f64;
    sorted[below] + fraction * (sorted[above] - sorted[below])
}

/// The median of an ascending slice: its middle value, or the midpoint of its middle two for
/// an even count. NaN for an empty slice.
pub fn median_of_sorted(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// The upper median of an ascending slice: its middle value, or the upper of its middle two
/// for an even count. NaN for an empty slice.
pub fn upper_median_of_sorted(sorted: &[f64]) -> f64 {
    sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The nearest-rank quantile `q` of an ascending slice: the value of rank ⌈q·n⌉, clamped to
/// the first and the last (so `q` below 0, or NaN, gives the smallest value and `q` above 1
/// the largest). NaN for an empty slice.
pub fn nearest_rank_of_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_four_rules_on_an_even_and_an_odd_sample() {
        let even = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(quantile_of_sorted(&even, 0.5), 3.0);
        assert_eq!(median_of_sorted(&even), 3.0);
        assert_eq!(upper_median_of_sorted(&even), 4.0);
        assert_eq!(nearest_rank_of_sorted(&even, 0.5), 2.0);
        assert_eq!(nearest_rank_of_sorted(&even, 0.75), 4.0);
        assert_eq!(nearest_rank_of_sorted(&even, 0.0), 1.0);
        let odd = [1.0, 2.0, 4.0];
        assert_eq!(quantile_of_sorted(&odd, 0.5), 2.0);
        assert_eq!(median_of_sorted(&odd), 2.0);
        assert_eq!(upper_median_of_sorted(&odd), 2.0);
        assert_eq!(nearest_rank_of_sorted(&odd, 0.5), 2.0);
        assert_eq!(quantile_of_sorted(&odd, 0.25), 1.5);
    }

    #[test]
    fn an_empty_sample_or_a_fraction_outside_the_unit_interval_gives_nan() {
        assert!(quantile_of_sorted(&[], 0.5).is_nan());
        assert!(median_of_sorted(&[]).is_nan());
        assert!(upper_median_of_sorted(&[]).is_nan());
        assert!(nearest_rank_of_sorted(&[], 0.5).is_nan());
        assert!(quantile_of_sorted(&[1.0], 1.5).is_nan());
        assert_eq!(nearest_rank_of_sorted(&[1.0, 2.0], -0.1), 1.0);
        assert_eq!(nearest_rank_of_sorted(&[1.0, 2.0], 1.5), 2.0);
    }

    #[test]
    fn a_nan_sorts_to_the_top_and_is_returned_where_its_rank_falls() {
        let mut v = vec![f64::NAN, 3.0, 1.0, 2.0];
        sort(&mut v);
        assert_eq!(&v[..3], &[1.0, 2.0, 3.0]);
        assert!(v[3].is_nan());
        assert_eq!(upper_median_of_sorted(&v), 3.0);
        assert!(quantile_of_sorted(&v, 0.9).is_nan());
        assert!(nearest_rank_of_sorted(&v, 1.0).is_nan());
    }
}
