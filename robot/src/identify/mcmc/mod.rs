//! Seeded Bayesian sampling for parameter identification.
//!
//! The module is organised as follows:
//!
//! - [`map`]: a bounded Nelder–Mead search for the maximum a posteriori (MAP)
//!   point and a finite-difference Laplace covariance at that point.
//! - [`dram`]: delayed-rejection adaptive Metropolis with several chains
//!   advanced in lockstep, optionally mixed with independence steps.
//! - [`independence`]: the fixed Gaussian proposal of those independence steps
//!   (the Laplace approximation at the MAP).
//! - [`ensemble`]: the affine-invariant ensemble sampler with the stretch move.
//! - `chains`: the run driver both samplers share (the chains' storage, the run loop,
//!   progress); each sampler supplies one iteration.
//! - [`diagnostics`]: rank-normalised split R-hat, effective sample sizes,
//!   integrated autocorrelation times, posterior summaries and
//!   simulation-based-calibration helpers.
//!
//! Every random decision comes from a ChaCha8 generator derived from a
//! caller-supplied seed, so a run is reproducible bit for bit. The module
//! starts no threads: the only place where work may run in parallel is the
//! caller's [`LogDensity::log_density_batch`], and every sampler groups the
//! proposals of one stage into a single batch so that such an implementation
//! can evaluate them concurrently. The random streams are consumed in a fixed
//! order that does not depend on how the batch is evaluated.

mod chains;
pub mod diagnostics;
pub mod dram;
pub mod ensemble;
pub mod independence;
pub mod map;

#[cfg(test)]
mod test_support;
#[cfg(test)]
mod tests;

use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use thiserror::Error;

/// A log-density (unnormalised log posterior) evaluated in batches.
pub trait LogDensity {
    /// Number of parameters of the density.
    fn dim(&self) -> usize;

    /// Fills `out[i]` with log π(`thetas[i]`); `f64::NEG_INFINITY` outside the support.
    /// Implementations may evaluate the batch in parallel.
    ///
    /// The samplers and the optimiser pass `out` with the same length as
    /// `thetas`, pre-filled with `f64::NEG_INFINITY`, and treat a NaN result
    /// as outside the support. A result of `f64::INFINITY` is reported as
    /// [`McmcError::PositiveInfiniteLogDensity`].
    fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]);

    /// log π(`theta`), evaluated as a batch of one.
    fn log_density(&self, theta: &[f64]) -> f64 {
        let mut out = [f64::NEG_INFINITY];
        self.log_density_batch(&[theta.to_vec()], &mut out);
        out[0]
    }
}

/// Errors reported by the samplers, the optimiser and the diagnostics.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum McmcError {
    /// A vector or matrix does not have the size the context requires.
    #[error("dimension mismatch in {context}: expected {expected}, found {found}")]
    DimensionMismatch {
        /// What was being checked.
        context: &'static str,
        /// The size required.
        expected: usize,
        /// The size given.
        found: usize,
    },
    /// The parameter space has no dimensions.
    #[error("the parameter space must have at least one dimension")]
    ZeroDimension,
    /// Fewer chains than the method requires.
    #[error("at least {required} chains are required, {found} were given")]
    TooFewChains {
        /// Minimum number of chains.
        required: usize,
        /// Number of chains given.
        found: usize,
    },
    /// The ensemble has fewer than twice as many walkers as dimensions.
    #[error(
        "the ensemble needs at least {required} walkers (twice the dimension), {found} were given"
    )]
    TooFewWalkers {
        /// Minimum number of walkers.
        required: usize,
        /// Number of walkers given.
        found: usize,
    },
    /// The ensemble has an odd number of walkers and cannot be split in halves.
    #[error("the ensemble needs an even number of walkers, {0} were given")]
    OddWalkerCount(usize),
    /// The initial walkers span a lower-dimensional affine subspace, which
    /// the stretch move can never leave.
    #[error(
        "the initial walkers are not affinely independent (condition number {condition_number:e})"
    )]
    DegenerateEnsemble {
        /// Condition number of the column-normalised, centred walker matrix.
        condition_number: f64,
    },
    /// An argument or configuration value is outside its valid range.
    #[error("invalid argument: {0}")]
    InvalidArgument(&'static str),
    /// A chain or walker starts where the log density is not finite.
    #[error("start point {chain} has log density {value}, which is not finite")]
    StartOutsideSupport {
        /// Index of the chain or walker.
        chain: usize,
        /// The log density found there.
        value: f64,
    },
    /// The target returned +∞, which no Metropolis-type rule can handle.
    #[error("the log density returned +inf")]
    PositiveInfiniteLogDensity,
    /// A matrix that must be symmetric positive definite is not.
    #[error("{0} is not symmetric positive definite")]
    NotPositiveDefinite(&'static str),
    /// An input contains NaN or an infinity where finite values are required.
    #[error("{0} contains a non-finite value")]
    NonFinite(&'static str),
    /// Too few draws for the requested diagnostic.
    #[error("at least {required} draws per chain are required, {found} were given")]
    TooFewDraws {
        /// Minimum number of draws per chain.
        required: usize,
        /// Number of draws per chain given.
        found: usize,
    },
    /// Chains of different lengths were passed where equal lengths are required.
    #[error("all chains must have the same number of draws")]
    UnequalChainLengths,
    /// A bound pair is not finite or not strictly increasing.
    #[error("invalid bounds for parameter {index}: lower {lower}, upper {upper}")]
    InvalidBounds {
        /// Index of the parameter.
        index: usize,
        /// Lower bound given.
        lower: f64,
        /// Upper bound given.
        upper: f64,
    },
    /// A point lies outside its box.
    #[error("parameter {index} of the start point lies outside the bounds")]
    OutsideBounds {
        /// Index of the first offending parameter.
        index: usize,
    },
    /// The optimiser found no point with a finite log density.
    #[error("no evaluated point has a finite log density")]
    NoFiniteLogDensity,
}

/// State of a sampler run, passed to the optional progress callback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Iterations completed in the current call to `run`.
    pub iterations_done: usize,
    /// Iterations requested in the current call to `run`.
    pub iterations_total: usize,
    /// Iterations completed since the sampler was created, which equals the
    /// number of stored draws per chain.
    pub iterations_overall: usize,
    /// Fraction of chain-iterations since creation that moved the chain.
    pub acceptance_rate: f64,
    /// Largest classic split R-hat over the parameters, computed on the
    /// latest half of every chain's draws (see
    /// [`diagnostics::progress_split_rhat`]). `None` while that half holds
    /// fewer than four draws per chain.
    pub max_split_rhat: Option<f64>,
}

/// Draws of several chains (or walkers) with equal lengths.
///
/// Each chain is stored row-major: draw `i` of a chain occupies
/// `dim` consecutive values starting at `i * dim`.
#[derive(Debug, Clone, PartialEq)]
pub struct Draws {
    dim: usize,
    chains: Vec<Vec<f64>>,
}

impl Draws {
    /// Builds draws from nested vectors: `chains[c][i]` is draw `i` of chain `c`.
    ///
    /// Requires at least one chain, `dim >= 1`, every draw of length `dim`
    /// and every chain of the same length.
    pub fn from_chains(dim: usize, chains: &[Vec<Vec<f64>>]) -> Result<Self, McmcError> {
        if dim == 0 {
            return Err(McmcError::ZeroDimension);
        }
        let Some(first) = chains.first() else {
            return Err(McmcError::TooFewChains {
                required: 1,
                found: 0,
            });
        };
        let n_draws = first.len();
        let mut flat_chains = Vec::with_capacity(chains.len());
        for chain in chains {
            if chain.len() != n_draws {
                return Err(McmcError::UnequalChainLengths);
            }
            let mut flat = Vec::with_capacity(n_draws * dim);
            for draw in chain {
                if draw.len() != dim {
                    return Err(McmcError::DimensionMismatch {
                        context: "draw",
                        expected: dim,
                        found: draw.len(),
                    });
                }
                flat.extend_from_slice(draw);
            }
            flat_chains.push(flat);
        }
        Ok(Self {
            dim,
            chains: flat_chains,
        })
    }

    /// An empty set of `n_chains` chains in `dim` dimensions.
    pub(crate) fn empty(dim: usize, n_chains: usize) -> Self {
        Self {
            dim,
            chains: vec![Vec::new(); n_chains],
        }
    }

    /// Appends one draw to every chain; `states[c]` goes to chain `c`.
    pub(crate) fn push(&mut self, states: &[Vec<f64>]) {
        for (chain, state) in self.chains.iter_mut().zip(states) {
            chain.extend_from_slice(state);
        }
    }

    /// Number of parameters per draw.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of chains.
    pub fn n_chains(&self) -> usize {
        self.chains.len()
    }

    /// Number of draws in each chain.
    pub fn n_draws(&self) -> usize {
        self.chains
            .first()
            .map_or(0, |chain| chain.len() / self.dim)
    }

    /// The draws of chain `chain`, row-major, or `None` if there is no such chain.
    pub fn chain(&self, chain: usize) -> Option<&[f64]> {
        self.chains.get(chain).map(Vec::as_slice)
    }

    /// Draw `index` of chain `chain`, or `None` if either index is out of range.
    pub fn draw(&self, chain: usize, index: usize) -> Option<&[f64]> {
        let values = self.chains.get(chain)?;
        values.get(index * self.dim..(index + 1) * self.dim)
    }

    /// The trace of parameter `parameter` in every chain, or `None` if the
    /// parameter index is out of range.
    pub fn parameter_traces(&self, parameter: usize) -> Option<Vec<Vec<f64>>> {
        if parameter >= self.dim {
            return None;
        }
        Some(
            self.chains
                .iter()
                .map(|chain| {
                    chain
                        .iter()
                        .skip(parameter)
                        .step_by(self.dim)
                        .copied()
                        .collect()
                })
                .collect(),
        )
    }

    /// All draws of all chains as one matrix with one draw per row, chain 0 first.
    pub fn pooled_matrix(&self) -> DMatrix<f64> {
        let rows = self.n_chains() * self.n_draws();
        let values: Vec<f64> = self.chains.iter().flatten().copied().collect();
        DMatrix::from_row_slice(rows, self.dim, &values)
    }

    /// The draws as nested vectors: `result[c][i]` is draw `i` of chain `c`.
    pub fn to_nested(&self) -> Vec<Vec<Vec<f64>>> {
        self.chains
            .iter()
            .map(|chain| chain.chunks_exact(self.dim).map(<[f64]>::to_vec).collect())
            .collect()
    }

    /// A copy without the first `burn` draws of every chain; empty chains if
    /// `burn` is at least the number of draws.
    pub fn after(&self, burn: usize) -> Self {
        let start = burn.min(self.n_draws()) * self.dim;
        Self {
            dim: self.dim,
            chains: self
                .chains
                .iter()
                .map(|chain| chain[start..].to_vec())
                .collect(),
        }
    }

    /// A copy that keeps draws `0, step, 2·step, …` of every chain; a `step`
    /// of zero is treated as one.
    pub fn thinned(&self, step: usize) -> Self {
        let step = step.max(1);
        Self {
            dim: self.dim,
            chains: self
                .chains
                .iter()
                .map(|chain| {
                    chain
                        .chunks_exact(self.dim)
                        .step_by(step)
                        .flatten()
                        .copied()
                        .collect()
                })
                .collect(),
        }
    }
}

/// `count` points drawn from N(`center`, `scale`² · `covariance`) with a
/// ChaCha8 generator seeded by `seed`, for example to start ensemble walkers
/// or dispersed DRAM chains around a MAP estimate.
///
/// The points are not checked against any support; a sampler reports a start
/// with a non-finite log density as [`McmcError::StartOutsideSupport`].
pub fn gaussian_ball(
    center: &[f64],
    covariance: &DMatrix<f64>,
    scale: f64,
    count: usize,
    seed: u64,
) -> Result<Vec<Vec<f64>>, McmcError> {
    let dim = center.len();
    if dim == 0 {
        return Err(McmcError::ZeroDimension);
    }
    if covariance.nrows() != dim || covariance.ncols() != dim {
        return Err(McmcError::DimensionMismatch {
            context: "gaussian ball covariance",
            expected: dim,
            found: covariance.nrows().max(covariance.ncols()),
        });
    }
    if !(scale.is_finite() && scale >= 0.0) {
        return Err(McmcError::InvalidArgument(
            "the ball scale must be finite and non-negative",
        ));
    }
    if center.iter().any(|v| !v.is_finite()) {
        return Err(McmcError::NonFinite("the ball centre"));
    }
    let factor = cholesky_factor(covariance, "the ball covariance")?;
    let mut rng = seeded_rng(seed, streams::GAUSSIAN_BALL);
    let mut normals = vec![0.0; dim];
    Ok((0..count)
        .map(|_| {
            fill_standard_normal(&mut rng, &mut normals);
            let mut point = vec![0.0; dim];
            correlated_step(&mut point, center, &factor, &normals, scale);
            point
        })
        .collect())
}

/// ChaCha stream numbers that keep the random sequences of the different
/// consumers of one seed disjoint. DRAM chain `c` uses stream `c`.
pub(crate) mod streams {
    /// Stream of the ensemble sampler.
    pub const ENSEMBLE: u64 = 1 << 32;
    /// Stream of [`super::gaussian_ball`].
    pub const GAUSSIAN_BALL: u64 = (1 << 32) + 1;
}

/// A ChaCha8 generator for `seed` on stream `stream`.
pub(crate) fn seeded_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Overwrites `values` with independent standard normal variates.
pub(crate) fn fill_standard_normal(rng: &mut ChaCha8Rng, values: &mut [f64]) {
    use rand::Rng;
    for value in values {
        *value = rng.sample(StandardNormal);
    }
}

/// Sets `out = center + scale · L · normals` for a lower-triangular `factor` L.
pub(crate) fn correlated_step(
    out: &mut [f64],
    center: &[f64],
    factor: &DMatrix<f64>,
    normals: &[f64],
    scale: f64,
) {
    for (row, (value, centre)) in out.iter_mut().zip(center).enumerate() {
        let offset: f64 = (0..=row).map(|col| factor[(row, col)] * normals[col]).sum();
        *value = centre + scale * offset;
    }
}

/// Lower Cholesky factor of a finite symmetric positive-definite matrix.
pub(crate) fn cholesky_factor(
    matrix: &DMatrix<f64>,
    what: &'static str,
) -> Result<DMatrix<f64>, McmcError> {
    if matrix.iter().any(|v| !v.is_finite()) {
        return Err(McmcError::NonFinite(what));
    }
    let scale = matrix.amax();
    let asymmetry = (matrix - matrix.transpose()).amax();
    if asymmetry > 1e-12 * scale {
        return Err(McmcError::NotPositiveDefinite(what));
    }
    nalgebra::Cholesky::new(matrix.clone())
        .map(|cholesky| cholesky.l())
        .ok_or(McmcError::NotPositiveDefinite(what))
}

/// Checks that there is at least one start, that all starts have the same
/// positive length and contain only finite values, and returns that length.
pub(crate) fn validate_starts(starts: &[Vec<f64>]) -> Result<usize, McmcError> {
    let Some(first) = starts.first() else {
        return Err(McmcError::TooFewChains {
            required: 1,
            found: 0,
        });
    };
    let dim = first.len();
    if dim == 0 {
        return Err(McmcError::ZeroDimension);
    }
    for start in starts {
        if start.len() != dim {
            return Err(McmcError::DimensionMismatch {
                context: "start point",
                expected: dim,
                found: start.len(),
            });
        }
        if start.iter().any(|v| !v.is_finite()) {
            return Err(McmcError::NonFinite("a start point"));
        }
    }
    Ok(dim)
}

/// Checks that the target has the dimension the sampler was built for.
pub(crate) fn check_target_dim<T: LogDensity + ?Sized>(
    target: &T,
    dim: usize,
) -> Result<(), McmcError> {
    if target.dim() == dim {
        Ok(())
    } else {
        Err(McmcError::DimensionMismatch {
            context: "target dimension",
            expected: dim,
            found: target.dim(),
        })
    }
}

/// Evaluates a batch: pre-fills `out` with −∞, maps NaN results to −∞ and
/// rejects +∞.
pub(crate) fn evaluate_batch<T: LogDensity + ?Sized>(
    target: &T,
    thetas: &[Vec<f64>],
    out: &mut [f64],
) -> Result<(), McmcError> {
    out.fill(f64::NEG_INFINITY);
    target.log_density_batch(thetas, out);
    for value in out.iter_mut() {
        if value.is_nan() {
            *value = f64::NEG_INFINITY;
        } else if *value == f64::INFINITY {
            return Err(McmcError::PositiveInfiniteLogDensity);
        }
    }
    Ok(())
}

/// Evaluates the start points and checks that each has a finite log density.
pub(crate) fn evaluate_starts<T: LogDensity + ?Sized>(
    target: &T,
    starts: &[Vec<f64>],
) -> Result<Vec<f64>, McmcError> {
    let mut values = vec![f64::NEG_INFINITY; starts.len()];
    evaluate_batch(target, starts, &mut values)?;
    if let Some((chain, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(McmcError::StartOutsideSupport { chain, value });
    }
    Ok(values)
}

/// Calls the progress callback every `every` iterations and after the last one.
pub(crate) fn report_progress(
    progress: &mut Option<&mut dyn FnMut(&Progress)>,
    every: usize,
    iterations_done: usize,
    iterations_total: usize,
    build: impl FnOnce() -> Progress,
) {
    if let Some(callback) = progress.as_deref_mut()
        && (iterations_done.is_multiple_of(every) || iterations_done == iterations_total)
    {
        callback(&build());
    }
}

#[cfg(test)]
mod core_tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    fn two_chains() -> Vec<Vec<Vec<f64>>> {
        vec![
            vec![vec![1.0, 2.0], vec![3.0, 4.0], vec![5.0, 6.0]],
            vec![vec![-1.0, -2.0], vec![-3.0, -4.0], vec![-5.0, -6.0]],
        ]
    }

    #[test]
    fn draws_accessors_agree_with_the_nested_input() {
        let nested = two_chains();
        let draws = Draws::from_chains(2, &nested).unwrap();
        assert_eq!(draws.dim(), 2);
        assert_eq!(draws.n_chains(), 2);
        assert_eq!(draws.n_draws(), 3);
        assert_eq!(draws.to_nested(), nested);
        assert_eq!(draws.draw(1, 2), Some(&[-5.0, -6.0][..]));
        assert_eq!(draws.draw(1, 3), None);
        assert_eq!(draws.draw(2, 0), None);
        assert_eq!(draws.chain(0), Some(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0][..]));
        assert_eq!(
            draws.parameter_traces(1),
            Some(vec![vec![2.0, 4.0, 6.0], vec![-2.0, -4.0, -6.0]])
        );
        assert_eq!(draws.parameter_traces(2), None);
        let pooled = draws.pooled_matrix();
        assert_eq!(pooled.shape(), (6, 2));
        assert_eq!(pooled[(3, 0)], -1.0);
        assert_eq!(pooled[(2, 1)], 6.0);
        let after = draws.after(1);
        assert_eq!(after.n_draws(), 2);
        assert_eq!(after.draw(0, 0), Some(&[3.0, 4.0][..]));
        assert_eq!(draws.after(10).n_draws(), 0);
        let thinned = draws.thinned(2);
        assert_eq!(
            thinned.to_nested()[1],
            vec![vec![-1.0, -2.0], vec![-5.0, -6.0]]
        );
        assert_eq!(draws.thinned(0), draws);
    }

    #[test]
    fn draws_reject_malformed_input() {
        assert_eq!(
            Draws::from_chains(0, &two_chains()),
            Err(McmcError::ZeroDimension)
        );
        assert!(matches!(
            Draws::from_chains(2, &[]),
            Err(McmcError::TooFewChains { .. })
        ));
        let mut unequal = two_chains();
        unequal[1].pop();
        assert_eq!(
            Draws::from_chains(2, &unequal),
            Err(McmcError::UnequalChainLengths)
        );
        assert!(matches!(
            Draws::from_chains(3, &two_chains()),
            Err(McmcError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn gaussian_ball_has_the_requested_moments_and_is_seeded() {
        let covariance = DMatrix::from_row_slice(2, 2, &[4.0, 1.2, 1.2, 1.0]);
        let centre = [3.0, -1.0];
        let scale = 0.5;
        let n = 20_000;
        let points = gaussian_ball(&centre, &covariance, scale, n, 17).unwrap();
        assert_eq!(
            points,
            gaussian_ball(&centre, &covariance, scale, n, 17).unwrap()
        );
        assert_ne!(
            points,
            gaussian_ball(&centre, &covariance, scale, n, 18).unwrap()
        );
        let draws = Draws::from_chains(2, &[points]).unwrap();
        let sample_covariance = diagnostics::covariance_matrix(&draws).unwrap();
        let summary = diagnostics::summarise(&draws).unwrap();
        for i in 0..2 {
            let sd = scale * covariance[(i, i)].sqrt();
            assert!((summary[i].mean - centre[i]).abs() < 4.0 * sd / (n as f64).sqrt());
            let variance = scale * scale * covariance[(i, i)];
            assert!(
                (sample_covariance[(i, i)] / variance - 1.0).abs() < 4.0 * (2.0 / n as f64).sqrt()
            );
        }
        let rho = sample_covariance[(0, 1)]
            / (sample_covariance[(0, 0)] * sample_covariance[(1, 1)]).sqrt();
        assert!((rho - 0.6).abs() < 4.0 * (1.0 - 0.36) / (n as f64).sqrt());
    }

    #[test]
    fn gaussian_ball_rejects_invalid_arguments() {
        let identity = DMatrix::identity(2, 2);
        assert_eq!(
            gaussian_ball(&[], &identity, 1.0, 3, 0),
            Err(McmcError::ZeroDimension)
        );
        assert!(gaussian_ball(&[0.0, 0.0, 0.0], &identity, 1.0, 3, 0).is_err());
        assert!(gaussian_ball(&[0.0, 0.0], &identity, -1.0, 3, 0).is_err());
        assert!(gaussian_ball(&[f64::NAN, 0.0], &identity, 1.0, 3, 0).is_err());
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(
            gaussian_ball(&[0.0, 0.0], &indefinite, 1.0, 3, 0),
            Err(McmcError::NotPositiveDefinite("the ball covariance"))
        );
    }

    #[test]
    fn the_default_log_density_is_a_batch_of_one() {
        struct Quadratic;
        impl LogDensity for Quadratic {
            fn dim(&self) -> usize {
                1
            }
            fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
                for (theta, value) in thetas.iter().zip(out.iter_mut()) {
                    *value = -theta[0] * theta[0];
                }
            }
        }
        assert_eq!(Quadratic.log_density(&[3.0]), -9.0);
    }

    #[test]
    fn batches_map_nan_to_negative_infinity_and_reject_positive_infinity() {
        struct Fixed(Vec<f64>);
        impl LogDensity for Fixed {
            fn dim(&self) -> usize {
                1
            }
            fn log_density_batch(&self, _thetas: &[Vec<f64>], out: &mut [f64]) {
                out.copy_from_slice(&self.0);
            }
        }
        let thetas = vec![vec![0.0]; 3];
        let mut out = vec![0.0; 3];
        evaluate_batch(
            &Fixed(vec![1.0, f64::NAN, f64::NEG_INFINITY]),
            &thetas,
            &mut out,
        )
        .unwrap();
        assert_eq!(out, vec![1.0, f64::NEG_INFINITY, f64::NEG_INFINITY]);
        assert_eq!(
            evaluate_batch(&Fixed(vec![1.0, f64::INFINITY, 0.0]), &thetas, &mut out),
            Err(McmcError::PositiveInfiniteLogDensity)
        );
    }
}
