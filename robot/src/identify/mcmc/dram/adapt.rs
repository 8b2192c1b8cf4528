//! The adaptation's estimates: the pooled running moments of the draws, and the Cholesky
//! factor of the refreshed proposal covariance, repaired with jitter when it is singular.

use nalgebra::{DMatrix, DVector};

/// Smallest jitter tried, relative to the mean diagonal of the proposal covariance.
const FIRST_JITTER: f64 = 1e-12;

/// Factor between successive jitter attempts.
const JITTER_GROWTH: f64 = 10.0;

/// Running mean and scatter matrix of a stream of points (Welford's update).
#[derive(Debug, Clone)]
pub(super) struct RunningMoments {
    count: usize,
    pub(super) mean: DVector<f64>,
    /// Σ (x − mean)(x − mean)ᵀ over the points seen.
    scatter: DMatrix<f64>,
}

impl RunningMoments {
    pub(super) fn new(dim: usize) -> Self {
        Self {
            count: 0,
            mean: DVector::zeros(dim),
            scatter: DMatrix::zeros(dim, dim),
        }
    }

    pub(super) fn push(&mut self, point: &[f64]) {
        self.count += 1;
        let n = self.count as f64;
        let delta = DVector::from_column_slice(point) - &self.mean;
        // M₂ ← M₂ + (n − 1)/n · δδᵀ with δ the deviation from the old mean;
        // the rank-one update keeps the matrix exactly symmetric.
        self.scatter.ger((n - 1.0) / n, &delta, &delta, 1.0);
        self.mean.axpy(1.0 / n, &delta, 1.0);
    }

    pub(super) fn covariance(&self) -> Option<DMatrix<f64>> {
        (self.count >= 2).then(|| &self.scatter / (self.count as f64 - 1.0))
    }
}

/// A positive-definite matrix and its lower Cholesky factor.
#[derive(Debug)]
pub(super) struct Factorised {
    pub(super) matrix: DMatrix<f64>,
    pub(super) factor: DMatrix<f64>,
    pub(super) jittered: bool,
}

/// Cholesky factor of `matrix`, adding τ·I with τ = 10⁻¹², 10⁻¹¹, … up to
/// 1 times the mean diagonal when the plain factorisation fails. `None` if
/// the matrix is not finite, has a non-positive mean diagonal, or stays
/// indefinite.
pub(super) fn cholesky_with_jitter(matrix: DMatrix<f64>) -> Option<Factorised> {
    if matrix.iter().any(|v| !v.is_finite()) {
        return None;
    }
    if let Some(cholesky) = nalgebra::Cholesky::new(matrix.clone()) {
        return Some(Factorised {
            factor: cholesky.l(),
            matrix,
            jittered: false,
        });
    }
    let dim = matrix.nrows();
    let mean_diagonal = matrix.trace() / dim as f64;
    if mean_diagonal <= 0.0 {
        return None;
    }
    let mut jitter = FIRST_JITTER * mean_diagonal;
    while jitter <= mean_diagonal {
        let mut jittered = matrix.clone();
        for i in 0..dim {
            jittered[(i, i)] += jitter;
        }
        if let Some(cholesky) = nalgebra::Cholesky::new(jittered.clone()) {
            return Some(Factorised {
                factor: cholesky.l(),
                matrix: jittered,
                jittered: true,
            });
        }
        jitter *= JITTER_GROWTH;
    }
    None
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    #[test]
    fn cholesky_with_jitter_repairs_singular_and_rejects_hopeless_matrices() {
        let singular = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        let repaired = cholesky_with_jitter(singular.clone()).unwrap();
        assert!(repaired.jittered);
        assert!((&repaired.factor * repaired.factor.transpose() - &repaired.matrix).amax() < 1e-12);
        assert!((&repaired.matrix - &singular).amax() <= 1.0);
        let definite = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        assert!(!cholesky_with_jitter(definite).unwrap().jittered);
        assert!(cholesky_with_jitter(DMatrix::zeros(2, 2)).is_none());
        let negative = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -5.0]);
        assert!(cholesky_with_jitter(negative).is_none());
        let mut with_nan = DMatrix::identity(2, 2);
        with_nan[(0, 1)] = f64::NAN;
        assert!(cholesky_with_jitter(with_nan).is_none());
    }

    #[test]
    fn running_moments_match_two_pass_estimates() {
        let points = [[1.0, 2.0], [3.0, -1.0], [0.5, 0.5], [2.0, 4.0], [-1.0, 0.0]];
        let mut moments = RunningMoments::new(2);
        for p in &points {
            moments.push(p);
        }
        let n = points.len() as f64;
        let mean: Vec<f64> = (0..2)
            .map(|j| points.iter().map(|p| p[j]).sum::<f64>() / n)
            .collect();
        let covariance = moments.covariance().unwrap();
        for i in 0..2 {
            for j in 0..2 {
                let expected = points
                    .iter()
                    .map(|p| (p[i] - mean[i]) * (p[j] - mean[j]))
                    .sum::<f64>()
                    / (n - 1.0);
                assert!((covariance[(i, j)] - expected).abs() < 1e-12);
            }
        }
    }
}
