//! The affine-invariant ensemble sampler with the stretch move.
//!
//! Goodman & Weare (2010), "Ensemble samplers with affine invariance",
//! Communications in Applied Mathematics and Computational Science 5(1), as
//! implemented in emcee 3 (Foreman-Mackey, Hogg, Lang & Goodman 2013,
//! PASP 125:306) by its default `StretchMove`:
//!
//! Every iteration assigns the walkers at random to two halves of equal
//! size (emcee's `randomize_split`). Each walker x_k of the first half
//! picks a partner x_j uniformly from the second half and a stretch factor
//! z from g(z) ∝ 1/√z on [1/a, a], proposes y = x_j + z (x_k − x_j), and
//! accepts with probability min(1, z^{d−1} π(y)/π(x_k)). The second half is
//! then updated in the same way against the updated first half. The
//! proposals of each half form one [`LogDensity::log_density_batch`] call.
//!
//! All random numbers come from one ChaCha8 stream of the seed, drawn in a
//! fixed order: the split permutation, then per walker of a half its
//! stretch factor and partner, then per walker its acceptance uniform.

use super::chains::{Chains, Kernel};
use super::{
    Draws, LogDensity, McmcError, Progress, evaluate_batch, seeded_rng, streams, validate_starts,
};
use nalgebra::DMatrix;
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// Largest condition number of the centred, column-normalised walker
/// matrix accepted at start (emcee's `walkers_independent`).
const MAX_START_CONDITION_NUMBER: f64 = 1e8;

/// Settings of an [`EnsembleSampler`] run.
#[derive(Debug, Clone, PartialEq)]
pub struct EnsembleConfig {
    /// The stretch scale a of g(z) ∝ 1/√z on [1/a, a]; finite and greater than one.
    pub stretch_scale: f64,
    /// The progress callback runs every `progress_every` iterations and after
    /// the last one; at least one.
    pub progress_every: usize,
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        Self {
            stretch_scale: 2.0,
            progress_every: 500,
        }
    }
}

impl EnsembleConfig {
    fn validate(&self) -> Result<(), McmcError> {
        if !(self.stretch_scale.is_finite() && self.stretch_scale > 1.0) {
            return Err(McmcError::InvalidArgument(
                "stretch_scale must be finite and greater than one",
            ));
        }
        if self.progress_every == 0 {
            return Err(McmcError::InvalidArgument(
                "progress_every must be at least one",
            ));
        }
        Ok(())
    }
}

/// An ensemble of walkers advanced by the stretch move.
///
/// [`EnsembleSampler::run`] may be called repeatedly; a run of `a`
/// iterations followed by one of `b` gives the same draws as a single run
/// of `a + b`. Each walker's sequence of positions is stored as one chain
/// of the [`Draws`].
#[derive(Debug, Clone)]
pub struct EnsembleSampler {
    walkers: Chains,
    stretch: Stretch,
}

/// Everything of an [`EnsembleSampler`] but its walkers: the stream, the counts and the
/// buffers; one iteration (both halves) is its [`Kernel::iterate`].
#[derive(Debug, Clone)]
struct Stretch {
    config: EnsembleConfig,
    dim: usize,
    rng: ChaCha8Rng,
    accepted: Vec<usize>,
    scratch: Scratch,
}

/// Buffers reused by every iteration.
#[derive(Debug, Clone)]
struct Scratch {
    order: Vec<usize>,
    proposals: Vec<Vec<f64>>,
    proposal_log_densities: Vec<f64>,
    log_stretch_factors: Vec<f64>,
}

impl EnsembleSampler {
    /// Sets up an ensemble with one walker per start.
    ///
    /// Requires an even number of walkers, at least twice the dimension, and
    /// starts that span the parameter space (the centred, column-normalised
    /// walker matrix must have a condition number of at most 10⁸, since the
    /// stretch move never leaves the affine hull of the walkers). The starts
    /// are evaluated by the first call to [`EnsembleSampler::run`].
    pub fn new(
        config: EnsembleConfig,
        starts: Vec<Vec<f64>>,
        seed: u64,
    ) -> Result<Self, McmcError> {
        config.validate()?;
        let dim = validate_starts(&starts)?;
        let n_walkers = starts.len();
        if n_walkers < 2 * dim {
            return Err(McmcError::TooFewWalkers {
                required: 2 * dim,
                found: n_walkers,
            });
        }
        if !n_walkers.is_multiple_of(2) {
            return Err(McmcError::OddWalkerCount(n_walkers));
        }
        let condition_number = walker_condition_number(&starts);
        if condition_number.is_nan() || condition_number > MAX_START_CONDITION_NUMBER {
            return Err(McmcError::DegenerateEnsemble { condition_number });
        }
        let half = n_walkers / 2;
        Ok(Self {
            walkers: Chains::new(dim, starts),
            stretch: Stretch {
                config,
                dim,
                rng: seeded_rng(seed, streams::ENSEMBLE),
                accepted: vec![0; n_walkers],
                scratch: Scratch {
                    order: (0..n_walkers).collect(),
                    proposals: vec![vec![0.0; dim]; half],
                    proposal_log_densities: vec![f64::NEG_INFINITY; half],
                    log_stretch_factors: vec![0.0; half],
                },
            },
        })
    }

    /// Advances the ensemble by `n_iter` iterations, storing one draw per
    /// walker and iteration.
    ///
    /// The first call evaluates the starts and fails with
    /// [`McmcError::StartOutsideSupport`] if one has a non-finite log
    /// density. On an error the stored draws are those after the last
    /// complete iteration; the walkers may include the moves of the half
    /// that completed before the error.
    pub fn run<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        n_iter: usize,
        progress: Option<&mut dyn FnMut(&Progress)>,
    ) -> Result<(), McmcError> {
        let every = self.stretch.config.progress_every;
        self.walkers
            .run(&mut self.stretch, target, n_iter, every, progress)
    }

    /// The configuration the sampler was built with.
    pub fn config(&self) -> &EnsembleConfig {
        &self.stretch.config
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.stretch.dim
    }

    /// Number of walkers.
    pub fn n_walkers(&self) -> usize {
        self.walkers.n_chains()
    }

    /// Iterations completed, which equals the number of stored draws per walker.
    pub fn iterations(&self) -> usize {
        self.walkers.iterations()
    }

    /// All stored draws, one chain per walker.
    pub fn samples(&self) -> &Draws {
        self.walkers.draws()
    }

    /// The stored draws without the first `burn` of every walker.
    pub fn samples_after(&self, burn: usize) -> Draws {
        self.walkers.draws().after(burn)
    }

    /// Log density of every stored draw, per walker.
    pub fn log_densities(&self) -> &[Vec<f64>] {
        self.walkers.log_densities()
    }

    /// Log densities of the stored draws without the first `burn` of every walker.
    pub fn log_densities_after(&self, burn: usize) -> Vec<Vec<f64>> {
        self.walkers.log_densities_after(burn)
    }

    /// Current position of every walker.
    pub fn current_walkers(&self) -> &[Vec<f64>] {
        self.walkers.states()
    }

    /// Accepted proposals per walker.
    pub fn accepted(&self) -> &[usize] {
        &self.stretch.accepted
    }

    /// Fraction of accepted proposals per walker (emcee's
    /// `acceptance_fraction`); zeros before the first iteration.
    pub fn acceptance_fraction(&self) -> Vec<f64> {
        let iterations = self.walkers.iterations();
        self.stretch
            .accepted
            .iter()
            .map(|&count| {
                if iterations == 0 {
                    0.0
                } else {
                    count as f64 / iterations as f64
                }
            })
            .collect()
    }

    /// Fraction of accepted proposals over the whole ensemble.
    pub fn mean_acceptance_fraction(&self) -> f64 {
        self.walkers.acceptance_rate(self.stretch.moves())
    }
}

impl Kernel for Stretch {
    /// One iteration: both halves updated in turn.
    fn iterate<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        walkers: &mut [Vec<f64>],
        log_densities: &mut [f64],
    ) -> Result<(), McmcError> {
        let half = walkers.len() / 2;
        self.scratch.order.shuffle(&mut self.rng);
        for active_first in [true, false] {
            let (first, second) = self.scratch.order.split_at(half);
            let (active, complement) = if active_first {
                (first, second)
            } else {
                (second, first)
            };
            for (slot, &walker) in active.iter().enumerate() {
                let z = draw_stretch_factor(&mut self.rng, self.config.stretch_scale);
                let partner = complement[self.rng.random_range(0..half)];
                for ((proposal, &position), &anchor) in self.scratch.proposals[slot]
                    .iter_mut()
                    .zip(&walkers[walker])
                    .zip(&walkers[partner])
                {
                    *proposal = anchor + z * (position - anchor);
                }
                self.scratch.log_stretch_factors[slot] = (self.dim as f64 - 1.0) * z.ln();
            }
            evaluate_batch(
                target,
                &self.scratch.proposals,
                &mut self.scratch.proposal_log_densities,
            )?;
            for (slot, &walker) in active.iter().enumerate() {
                let log_ratio = self.scratch.log_stretch_factors[slot]
                    + self.scratch.proposal_log_densities[slot]
                    - log_densities[walker];
                if self.rng.random::<f64>().ln() < log_ratio {
                    std::mem::swap(&mut walkers[walker], &mut self.scratch.proposals[slot]);
                    log_densities[walker] = self.scratch.proposal_log_densities[slot];
                    self.accepted[walker] += 1;
                }
            }
        }
        Ok(())
    }

    fn moves(&self) -> usize {
        self.accepted.iter().sum()
    }
}

/// A draw from g(z) ∝ 1/√z on [1/a, a] by inversion: z = ((a − 1) u + 1)² / a.
fn draw_stretch_factor(rng: &mut ChaCha8Rng, scale: f64) -> f64 {
    let u: f64 = rng.random();
    ((scale - 1.0) * u + 1.0).powi(2) / scale
}

/// Condition number of the walker matrix after centring every column and
/// scaling it to unit maximum and then unit norm; infinite when a column is
/// constant or a value is not finite.
fn walker_condition_number(walkers: &[Vec<f64>]) -> f64 {
    let n = walkers.len();
    let dim = walkers.first().map_or(0, Vec::len);
    let mut matrix = DMatrix::from_fn(n, dim, |i, j| walkers[i][j]);
    if matrix.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    for mut column in matrix.column_iter_mut() {
        let mean = column.mean();
        column.add_scalar_mut(-mean);
        let max = column.amax();
        if max == 0.0 {
            return f64::INFINITY;
        }
        column /= max;
        let norm = column.norm();
        column /= norm;
    }
    let singular_values = matrix.singular_values();
    let smallest = singular_values.min();
    if smallest > 0.0 {
        singular_values.max() / smallest
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use crate::identify::mcmc::gaussian_ball;
    use crate::identify::mcmc::test_support::{BatchRecorder, GaussianTarget};

    fn gaussian_3d() -> GaussianTarget {
        GaussianTarget::new(
            vec![0.5, -1.0, 2.0],
            DMatrix::from_row_slice(3, 3, &[1.0, 0.5, 0.2, 0.5, 2.0, -0.3, 0.2, -0.3, 0.5]),
        )
    }

    fn ball(count: usize, seed: u64) -> Vec<Vec<f64>> {
        gaussian_ball(
            &[0.5, -1.0, 2.0],
            &DMatrix::identity(3, 3),
            0.1,
            count,
            seed,
        )
        .unwrap()
    }

    #[test]
    fn stretch_factor_follows_its_density() {
        // For g(z) ∝ z^{-1/2} on [1/a, a] with a = 2, E[z] = 7/6 and the
        // CDF is (√z − 1/√a) / (√a − 1/√a).
        let mut rng = seeded_rng(1, 0);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| draw_stretch_factor(&mut rng, 2.0)).collect();
        assert!(draws.iter().all(|&z| (0.5..=2.0).contains(&z)));
        let mean = draws.iter().sum::<f64>() / n as f64;
        let variance = draws.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n as f64;
        let standard_error = (variance / n as f64).sqrt();
        assert!(
            (mean - 7.0 / 6.0).abs() < 4.0 * standard_error,
            "mean {mean}"
        );
        let root_a = 2.0_f64.sqrt();
        let cdf = |z: f64| (z.sqrt() - 1.0 / root_a) / (root_a - 1.0 / root_a);
        for z in [0.6, 0.9, 1.0, 1.4, 1.8] {
            let empirical = draws.iter().filter(|&&d| d <= z).count() as f64 / n as f64;
            assert!((empirical - cdf(z)).abs() < 0.005, "z = {z}");
        }
    }

    #[test]
    fn walker_count_and_independence_are_checked() {
        let config = EnsembleConfig::default();
        assert_eq!(
            EnsembleSampler::new(config.clone(), ball(4, 0), 0).err(),
            Some(McmcError::TooFewWalkers {
                required: 6,
                found: 4
            })
        );
        assert_eq!(
            EnsembleSampler::new(config.clone(), ball(7, 0), 0).err(),
            Some(McmcError::OddWalkerCount(7))
        );
        // Walkers on a plane: the third coordinate is the sum of the others.
        let planar: Vec<Vec<f64>> = ball(8, 1)
            .into_iter()
            .map(|w| vec![w[0], w[1], w[0] + w[1]])
            .collect();
        assert!(matches!(
            EnsembleSampler::new(config.clone(), planar, 0),
            Err(McmcError::DegenerateEnsemble { .. })
        ));
        assert!(
            EnsembleSampler::new(
                EnsembleConfig {
                    stretch_scale: 1.0,
                    ..config.clone()
                },
                ball(8, 0),
                0
            )
            .is_err()
        );
        assert!(EnsembleSampler::new(config, ball(6, 0), 0).is_ok());
    }

    #[test]
    fn same_seed_gives_identical_draws_and_other_seed_differs() {
        let target = gaussian_3d();
        let run = |seed: u64| {
            let mut sampler =
                EnsembleSampler::new(EnsembleConfig::default(), ball(8, 2), seed).unwrap();
            sampler.run(&target, 300, None).unwrap();
            sampler
        };
        let first = run(10);
        let second = run(10);
        let other = run(11);
        let bits = |s: &EnsembleSampler| -> Vec<u64> {
            s.samples()
                .to_nested()
                .iter()
                .flatten()
                .flatten()
                .map(|v| v.to_bits())
                .collect()
        };
        assert_eq!(bits(&first), bits(&second));
        assert_eq!(first.accepted(), second.accepted());
        assert_ne!(bits(&first), bits(&other));
    }

    #[test]
    fn running_in_blocks_equals_one_run() {
        let target = gaussian_3d();
        let make = || EnsembleSampler::new(EnsembleConfig::default(), ball(8, 3), 5).unwrap();
        let mut whole = make();
        whole.run(&target, 250, None).unwrap();
        let mut blocks = make();
        blocks.run(&target, 120, None).unwrap();
        blocks.run(&target, 130, None).unwrap();
        assert_eq!(whole.samples(), blocks.samples());
        assert_eq!(whole.log_densities(), blocks.log_densities());
    }

    #[test]
    fn each_half_is_one_batch() {
        let recorder = BatchRecorder::new(gaussian_3d());
        let mut sampler = EnsembleSampler::new(EnsembleConfig::default(), ball(10, 4), 6).unwrap();
        sampler.run(&recorder, 20, None).unwrap();
        let sizes = recorder.batch_sizes();
        assert_eq!(sizes.len(), 1 + 2 * 20);
        assert_eq!(sizes[0], 10);
        assert!(sizes[1..].iter().all(|&size| size == 5));
    }

    #[test]
    fn progress_reports_the_ensemble_acceptance_fraction() {
        let target = gaussian_3d();
        let mut sampler = EnsembleSampler::new(
            EnsembleConfig {
                progress_every: 100,
                ..EnsembleConfig::default()
            },
            ball(8, 6),
            8,
        )
        .unwrap();
        let mut reports = Vec::new();
        {
            let mut record = |progress: &Progress| reports.push(*progress);
            sampler.run(&target, 200, Some(&mut record)).unwrap();
        }
        assert_eq!(reports.len(), 2);
        assert_eq!(reports[1].iterations_done, 200);
        assert_eq!(
            reports[1].acceptance_rate,
            sampler.mean_acceptance_fraction()
        );
        assert!(reports[1].max_split_rhat.is_some());
    }

    #[test]
    fn log_densities_match_the_stored_draws() {
        let target = gaussian_3d();
        let mut sampler = EnsembleSampler::new(EnsembleConfig::default(), ball(8, 5), 7).unwrap();
        sampler.run(&target, 50, None).unwrap();
        for (walker, values) in sampler.log_densities().iter().enumerate() {
            for (index, &value) in values.iter().enumerate() {
                let draw = sampler.samples().draw(walker, index).unwrap();
                assert!((target.log_density(draw) - value).abs() < 1e-12);
            }
        }
        let fractions = sampler.acceptance_fraction();
        assert_eq!(fractions.len(), 8);
        assert!(fractions.iter().all(|f| (0.0..=1.0).contains(f)));
        assert!(sampler.mean_acceptance_fraction() > 0.2);
    }
}
