//! Targets shared by the unit and statistical tests.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::LogDensity;
use nalgebra::{DMatrix, DVector};
use std::cell::RefCell;

/// log N(θ; mean, covariance) up to a constant, optionally restricted to a box
/// (−∞ outside).
#[derive(Debug, Clone)]
pub(crate) struct GaussianTarget {
    mean: DVector<f64>,
    precision: DMatrix<f64>,
    bounds: Option<(Vec<f64>, Vec<f64>)>,
}

impl GaussianTarget {
    pub(crate) fn new(mean: Vec<f64>, covariance: DMatrix<f64>) -> Self {
        let precision = nalgebra::Cholesky::new(covariance)
            .expect("covariance must be positive definite")
            .inverse();
        Self {
            mean: DVector::from_vec(mean),
            precision,
            bounds: None,
        }
    }

    pub(crate) fn with_box(mut self, lower: Vec<f64>, upper: Vec<f64>) -> Self {
        self.bounds = Some((lower, upper));
        self
    }

    pub(crate) fn inside(&self, theta: &[f64]) -> bool {
        self.bounds.as_ref().is_none_or(|(lower, upper)| {
            theta
                .iter()
                .zip(lower.iter().zip(upper))
                .all(|(v, (lo, hi))| (lo..=hi).contains(&v))
        })
    }
}

impl LogDensity for GaussianTarget {
    fn dim(&self) -> usize {
        self.mean.len()
    }

    fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
        for (theta, value) in thetas.iter().zip(out.iter_mut()) {
            *value = if self.inside(theta) {
                let d = DVector::from_column_slice(theta) - &self.mean;
                -0.5 * d.dot(&(&self.precision * &d))
            } else {
                f64::NEG_INFINITY
            };
        }
    }
}

/// Bayesian linear regression y = A θ + e, e ~ N(0, σ² I), with prior
/// θ ~ N(m₀, S₀): its posterior is Gaussian with precision AᵀA/σ² + S₀⁻¹.
#[derive(Debug, Clone)]
pub(crate) struct LinearGaussian {
    pub(crate) design: DMatrix<f64>,
    pub(crate) observations: DVector<f64>,
    pub(crate) noise_sd: f64,
    pub(crate) prior_mean: DVector<f64>,
    prior_precision: DMatrix<f64>,
}

impl LinearGaussian {
    pub(crate) fn new(
        design: DMatrix<f64>,
        observations: DVector<f64>,
        noise_sd: f64,
        prior_mean: DVector<f64>,
        prior_covariance: DMatrix<f64>,
    ) -> Self {
        let prior_precision = nalgebra::Cholesky::new(prior_covariance)
            .expect("prior covariance must be positive definite")
            .inverse();
        Self {
            design,
            observations,
            noise_sd,
            prior_mean,
            prior_precision,
        }
    }

    /// The same data and prior with a different assumed noise level.
    pub(crate) fn with_noise_sd(&self, noise_sd: f64) -> Self {
        Self {
            noise_sd,
            ..self.clone()
        }
    }

    /// Analytic posterior mean and covariance.
    pub(crate) fn posterior(&self) -> (DVector<f64>, DMatrix<f64>) {
        let noise_precision = 1.0 / (self.noise_sd * self.noise_sd);
        let precision =
            self.design.transpose() * &self.design * noise_precision + &self.prior_precision;
        let covariance = nalgebra::Cholesky::new(precision)
            .expect("posterior precision must be positive definite")
            .inverse();
        let mean = &covariance
            * (self.design.transpose() * &self.observations * noise_precision
                + &self.prior_precision * &self.prior_mean);
        (mean, covariance)
    }
}

impl LogDensity for LinearGaussian {
    fn dim(&self) -> usize {
        self.design.ncols()
    }

    fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
        for (theta, value) in thetas.iter().zip(out.iter_mut()) {
            let theta = DVector::from_column_slice(theta);
            let residual = &self.observations - &self.design * &theta;
            let deviation = &theta - &self.prior_mean;
            *value = -0.5 * residual.norm_squared() / (self.noise_sd * self.noise_sd)
                - 0.5 * deviation.dot(&(&self.prior_precision * &deviation));
        }
    }
}

/// Wraps a target and records the size of every batch it is asked for.
#[derive(Debug)]
pub(crate) struct BatchRecorder<T> {
    inner: T,
    sizes: RefCell<Vec<usize>>,
}

impl<T> BatchRecorder<T> {
    pub(crate) fn new(inner: T) -> Self {
        Self {
            inner,
            sizes: RefCell::new(Vec::new()),
        }
    }

    pub(crate) fn batch_sizes(&self) -> Vec<usize> {
        self.sizes.borrow().clone()
    }
}

impl<T: LogDensity> LogDensity for BatchRecorder<T> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
        self.sizes.borrow_mut().push(thetas.len());
        self.inner.log_density_batch(thetas, out);
    }
}
