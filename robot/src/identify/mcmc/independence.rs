//! A fixed Gaussian proposal for independence Metropolis–Hastings steps, mixed into
//! [`super::dram::MultiDram`]'s random walk.
//!
//! An independence step proposes y ~ q = N(μ, Σ) whatever the chain's state x and accepts it
//! with α = min(1, π(y) q(x) / (π(x) q(y))) (Tierney 1994, "Markov chains for exploring
//! posterior distributions", Ann. Statist. 22:1701–1762, §2.3.3; Gelman et al., Bayesian
//! Data Analysis, 3rd ed., §11.2 and §13.3 on approximations as jumping distributions). With
//! q the Laplace approximation at the MAP, a posterior close to Gaussian accepts nearly every
//! proposal, and each accepted one is a fresh, independent point: the chain's
//! autocorrelation time falls towards one. Where the approximation is poor the acceptance
//! falls and the random-walk steps carry the chain; the acceptance of these steps is itself
//! the measure of how Gaussian the posterior is.
//!
//! On a bounded support (the identification's prior box) q is bounded below, so π/q is
//! bounded and the independence kernel is uniformly ergodic (Mengersen & Tweedie 1996,
//! Ann. Statist. 24:101–121, Thm 2.1). The mixture with the random walk, the kind of each
//! step picked by a coin independent of the state, keeps π invariant as each kernel does
//! (Tierney 1994, §2.4).

use super::{McmcError, cholesky_factor, correlated_step, fill_standard_normal};
use nalgebra::{DMatrix, DVector};
use rand_chacha::ChaCha8Rng;

/// N(μ, Σ), sampled through the lower Cholesky factor L of Σ.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianProposal {
    mean: Vec<f64>,
    factor: DMatrix<f64>,
}

impl GaussianProposal {
    /// The proposal N(`mean`, `covariance`); the covariance must be finite, symmetric and
    /// positive definite, of the mean's dimension.
    pub fn new(mean: Vec<f64>, covariance: &DMatrix<f64>) -> Result<Self, McmcError> {
        if mean.is_empty() {
            return Err(McmcError::ZeroDimension);
        }
        if covariance.nrows() != mean.len() || covariance.ncols() != mean.len() {
            return Err(McmcError::DimensionMismatch {
                context: "independence proposal covariance",
                expected: mean.len(),
                found: covariance.nrows().max(covariance.ncols()),
            });
        }
        if mean.iter().any(|v| !v.is_finite()) {
            return Err(McmcError::NonFinite("the independence proposal's mean"));
        }
        let factor = cholesky_factor(covariance, "the independence proposal's covariance")?;
        Ok(Self { mean, factor })
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The mean μ.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Draws `out` ~ N(μ, Σ) with `normals` as scratch and returns ln q(`out`) up to the
    /// normalising constant (which cancels in α).
    pub(crate) fn sample(&self, rng: &mut ChaCha8Rng, normals: &mut [f64], out: &mut [f64]) -> f64 {
        fill_standard_normal(rng, normals);
        correlated_step(out, &self.mean, &self.factor, normals, 1.0);
        -0.5 * normals.iter().map(|z| z * z).sum::<f64>()
    }

    /// ln q(`x`) up to the normalising constant, as `sample` returns it: −½‖L⁻¹(x − μ)‖².
    pub fn log_density(&self, x: &[f64]) -> f64 {
        let offset =
            DVector::from_iterator(self.dim(), x.iter().zip(&self.mean).map(|(xi, mi)| xi - mi));
        // L is a Cholesky factor: its diagonal is positive and the solve exists.
        match self.factor.solve_lower_triangular(&offset) {
            Some(z) => -0.5 * z.norm_squared(),
            None => f64::NEG_INFINITY,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use crate::identify::mcmc::seeded_rng;

    #[test]
    fn sampled_points_carry_the_density_the_solve_gives() {
        let cov = DMatrix::from_row_slice(3, 3, &[4.0, 1.2, 0.0, 1.2, 1.0, -0.3, 0.0, -0.3, 0.5]);
        let q = GaussianProposal::new(vec![1.0, -2.0, 0.5], &cov).unwrap();
        let mut rng = seeded_rng(7, 0);
        let (mut z, mut y) = (vec![0.0; 3], vec![0.0; 3]);
        for _ in 0..100 {
            let lq = q.sample(&mut rng, &mut z, &mut y);
            assert!(
                (lq - q.log_density(&y)).abs() < 1e-12,
                "{lq} {}",
                q.log_density(&y)
            );
        }
        assert_eq!(q.log_density(q.mean()), 0.0);
    }

    #[test]
    fn the_sample_moments_are_the_proposals() {
        let cov = DMatrix::from_row_slice(2, 2, &[2.0, -0.6, -0.6, 0.5]);
        let q = GaussianProposal::new(vec![3.0, -1.0], &cov).unwrap();
        let mut rng = seeded_rng(3, 1);
        let (mut z, mut y) = (vec![0.0; 2], vec![0.0; 2]);
        let n = 40_000;
        let (mut m, mut s) = (DVector::<f64>::zeros(2), DMatrix::<f64>::zeros(2, 2));
        let pts: Vec<DVector<f64>> = (0..n)
            .map(|_| {
                q.sample(&mut rng, &mut z, &mut y);
                DVector::from_column_slice(&y)
            })
            .collect();
        for p in &pts {
            m += p / n as f64;
        }
        for p in &pts {
            let d = p - &m;
            s += &d * d.transpose() / (n as f64 - 1.0);
        }
        // Monte Carlo error of a mean: sd/√n ≈ 0.007; of a covariance entry ≈ 0.015.
        assert!(
            (m[0] - 3.0).abs() < 0.04 && (m[1] + 1.0).abs() < 0.02,
            "{m}"
        );
        assert!((s - cov).amax() < 0.06, "sample covariance off");
    }

    #[test]
    fn bad_proposals_are_refused() {
        let cov = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            GaussianProposal::new(vec![0.0, 0.0], &cov),
            Err(McmcError::NotPositiveDefinite(_))
        ));
        assert!(matches!(
            GaussianProposal::new(vec![0.0], &DMatrix::identity(2, 2)),
            Err(McmcError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            GaussianProposal::new(vec![f64::NAN, 0.0], &DMatrix::identity(2, 2)),
            Err(McmcError::NonFinite(_))
        ));
        assert!(matches!(
            GaussianProposal::new(vec![], &DMatrix::identity(0, 0)),
            Err(McmcError::ZeroDimension)
        ));
    }
}
