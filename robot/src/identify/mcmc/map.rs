//! Maximum a posteriori search on a box and the Laplace covariance there.
//!
//! One file, about 600 lines: the simplex search and the Laplace Hessian share the box
//! handling and the batched evaluation.
//!
//! [`find_map`] minimises −log π by the Nelder–Mead simplex method in the
//! form of Lagarias, Reeds, Wright & Wright (1998), SIAM J. Optim. 9:112–147,
//! with the dimension-dependent coefficients of Gao & Han (2012),
//! Computational Optimization and Applications 51:259–277: reflection 1,
//! expansion 1 + 2/d, contraction 3/4 − 1/(2d), shrink 1 − 1/d (with d
//! raised to 2 for one-dimensional problems, where these become the
//! standard 1, 2, 1/2, 1/2). Every trial point is clamped into the box, so
//! the target is never evaluated outside it. A converged search is
//! restarted from its best point with a fresh simplex until a restart no
//! longer improves the optimum. The initial simplex and the shrink steps
//! are evaluated as single batches.
//!
//! [`laplace_approximation`] differentiates −log π twice by central
//! differences, all stencil points in one batch, and inverts the Hessian to
//! obtain the covariance of the Gaussian approximation at the mode.

use super::{LogDensity, McmcError, check_target_dim, evaluate_batch};
use nalgebra::{DMatrix, DVector};

/// A box ∏ [lowerᵢ, upperᵢ] with finite bounds and lowerᵢ < upperᵢ.
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl Bounds {
    /// A box from its lower and upper corners, which must have the same
    /// positive length, be finite, and satisfy `lower[i] < upper[i]`.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, McmcError> {
        if lower.is_empty() {
            return Err(McmcError::ZeroDimension);
        }
        if lower.len() != upper.len() {
            return Err(McmcError::DimensionMismatch {
                context: "upper bounds",
                expected: lower.len(),
                found: upper.len(),
            });
        }
        for (index, (&lo, &hi)) in lower.iter().zip(&upper).enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(McmcError::InvalidBounds {
                    index,
                    lower: lo,
                    upper: hi,
                });
            }
        }
        Ok(Self { lower, upper })
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.lower.len()
    }

    /// Lower corner.
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }

    /// Upper corner.
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }

    /// Width upperᵢ − lowerᵢ of every side.
    pub fn widths(&self) -> Vec<f64> {
        self.lower
            .iter()
            .zip(&self.upper)
            .map(|(lo, hi)| hi - lo)
            .collect()
    }

    /// Whether `point` has the box's dimension and lies inside it (bounds included).
    pub fn contains(&self, point: &[f64]) -> bool {
        point.len() == self.dim()
            && point
                .iter()
                .zip(self.lower.iter().zip(&self.upper))
                .all(|(v, (lo, hi))| (lo..=hi).contains(&v))
    }

    /// Index of the first coordinate of `point` outside its bounds (NaN
    /// counts as outside), or `None` if all are inside.
    fn first_outside(&self, point: &[f64]) -> Option<usize> {
        point
            .iter()
            .zip(self.lower.iter().zip(&self.upper))
            .position(|(v, (lo, hi))| !(lo..=hi).contains(&v))
    }

    /// Moves every coordinate of `point` to the nearest value inside the box.
    pub fn clamp(&self, point: &mut [f64]) {
        for (value, (&lo, &hi)) in point.iter_mut().zip(self.lower.iter().zip(&self.upper)) {
            *value = value.clamp(lo, hi);
        }
    }
}

/// Settings of [`find_map`].
#[derive(Debug, Clone, PartialEq)]
pub struct NelderMeadConfig {
    /// Edge length of every initial simplex as a fraction of the box width
    /// in each coordinate; in (0, 1].
    pub initial_step: f64,
    /// A simplex has converged when every vertex lies within
    /// `x_tolerance` × box width of the best vertex in every coordinate …
    pub x_tolerance: f64,
    /// … and every vertex's −log π is within `f_tolerance` of the best. A
    /// restart counts as an improvement when it lowers −log π by more than
    /// `f_tolerance`.
    pub f_tolerance: f64,
    /// Evaluations of the target that the search never exceeds; at least
    /// 2(d + 1).
    pub max_evaluations: usize,
    /// Largest number of restarts after the first search.
    pub max_restarts: usize,
}

impl Default for NelderMeadConfig {
    fn default() -> Self {
        Self {
            initial_step: 0.1,
            x_tolerance: 1e-10,
            f_tolerance: 1e-10,
            max_evaluations: 20_000,
            max_restarts: 20,
        }
    }
}

impl NelderMeadConfig {
    fn validate(&self, dim: usize) -> Result<(), McmcError> {
        if !(self.initial_step > 0.0 && self.initial_step <= 1.0) {
            return Err(McmcError::InvalidArgument("initial_step must be in (0, 1]"));
        }
        let finite_non_negative = |value: f64| value.is_finite() && value >= 0.0;
        if !finite_non_negative(self.x_tolerance) || !finite_non_negative(self.f_tolerance) {
            return Err(McmcError::InvalidArgument(
                "tolerances must be finite and non-negative",
            ));
        }
        if self.max_evaluations < 2 * (dim + 1) {
            return Err(McmcError::InvalidArgument(
                "max_evaluations must be at least 2(d + 1)",
            ));
        }
        Ok(())
    }
}

/// Result of [`find_map`].
#[derive(Debug, Clone, PartialEq)]
pub struct MapEstimate {
    /// The best point found; it lies inside the box.
    pub theta: Vec<f64>,
    /// log π at `theta`.
    pub log_density: f64,
    /// Target evaluations used.
    pub evaluations: usize,
    /// Restarts performed after the first search.
    pub restarts: usize,
    /// Whether the last search met the tolerances and its restart brought no
    /// further improvement; false when the evaluation budget or the restart
    /// limit ended the search.
    pub converged: bool,
}

/// Where the covariance of a [`LaplaceApproximation`] comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CovarianceSource {
    /// The inverse of the finite-difference Hessian of −log π.
    InverseHessian,
    /// The diagonal fallback (`fallback_sd_fraction` × box width)², used
    /// because the Hessian was not finite or not positive definite.
    BoxDiagonal,
}

/// Settings of [`laplace_approximation`].
#[derive(Debug, Clone, PartialEq)]
pub struct HessianConfig {
    /// Finite-difference step in each coordinate as a fraction of the box
    /// width; in (0, 0.25].
    pub relative_step: f64,
    /// Standard deviation of the diagonal fallback covariance as a fraction
    /// of the box width; finite and positive.
    pub fallback_sd_fraction: f64,
}

impl Default for HessianConfig {
    fn default() -> Self {
        Self {
            relative_step: 1e-4,
            fallback_sd_fraction: 0.1,
        }
    }
}

/// Gaussian approximation of the posterior at a mode.
#[derive(Debug, Clone, PartialEq)]
pub struct LaplaceApproximation {
    /// The point the approximation was built at.
    pub mode: Vec<f64>,
    /// Central-difference Hessian of −log π; it holds non-finite entries
    /// when the stencil met points outside the support.
    pub hessian: DMatrix<f64>,
    /// The covariance estimate: the inverse Hessian if the Hessian is
    /// positive definite, otherwise the diagonal fallback.
    pub covariance: DMatrix<f64>,
    /// Which of the two the covariance is.
    pub source: CovarianceSource,
}

/// Maximises log π over `bounds` from `start` (which must lie in the box) by
/// restarted Nelder–Mead on −log π. See the module documentation.
pub fn find_map<T: LogDensity + ?Sized>(
    target: &T,
    bounds: &Bounds,
    start: &[f64],
    config: &NelderMeadConfig,
) -> Result<MapEstimate, McmcError> {
    let dim = bounds.dim();
    check_target_dim(target, dim)?;
    if start.len() != dim {
        return Err(McmcError::DimensionMismatch {
            context: "start point",
            expected: dim,
            found: start.len(),
        });
    }
    if let Some(index) = bounds.first_outside(start) {
        return Err(McmcError::OutsideBounds { index });
    }
    config.validate(dim)?;

    let mut search = Search {
        target,
        bounds,
        config,
        coefficients: Coefficients::gao_han(dim),
        evaluations: 0,
    };
    let first = search.run(start.to_vec(), None)?;
    let mut best = first.vertex;
    let mut outcome = first.outcome;
    let mut restarts = 0;
    let mut stalled = false;
    while outcome == Outcome::Converged && restarts < config.max_restarts {
        let restart = search.run(best.point.clone(), Some(best.cost))?;
        restarts += 1;
        outcome = restart.outcome;
        let improved = restart.vertex.cost < best.cost - config.f_tolerance;
        if restart.vertex.cost < best.cost {
            best = restart.vertex;
        }
        if !improved {
            stalled = true;
            break;
        }
    }
    if !best.cost.is_finite() {
        return Err(McmcError::NoFiniteLogDensity);
    }
    Ok(MapEstimate {
        theta: best.point,
        log_density: -best.cost,
        evaluations: search.evaluations,
        restarts,
        converged: stalled && outcome == Outcome::Converged,
    })
}

/// Central-difference Hessian of −log π at `mode` and the covariance of the
/// Laplace approximation.
///
/// The step in coordinate i is hᵢ = `relative_step` × widthᵢ. Where the
/// stencil would leave the box, its centre is moved inward to the nearest
/// point at least hᵢ from the bounds (the Hessian is then that of a point
/// within hᵢ of the mode; for a quadratic it is the same). Diagonal entries
/// use (f(x + hᵢeᵢ) − 2f(x) + f(x − hᵢeᵢ)) / hᵢ² and off-diagonal entries
/// the four-point formula, 1 + 2d² evaluations in one batch.
pub fn laplace_approximation<T: LogDensity + ?Sized>(
    target: &T,
    bounds: &Bounds,
    mode: &[f64],
    config: &HessianConfig,
) -> Result<LaplaceApproximation, McmcError> {
    let dim = bounds.dim();
    check_target_dim(target, dim)?;
    if mode.len() != dim {
        return Err(McmcError::DimensionMismatch {
            context: "mode",
            expected: dim,
            found: mode.len(),
        });
    }
    if let Some(index) = bounds.first_outside(mode) {
        return Err(McmcError::OutsideBounds { index });
    }
    if !(config.relative_step > 0.0 && config.relative_step <= 0.25) {
        return Err(McmcError::InvalidArgument(
            "relative_step must be in (0, 0.25]",
        ));
    }
    if !(config.fallback_sd_fraction.is_finite() && config.fallback_sd_fraction > 0.0) {
        return Err(McmcError::InvalidArgument(
            "fallback_sd_fraction must be finite and positive",
        ));
    }

    let widths = bounds.widths();
    let steps: Vec<f64> = widths.iter().map(|w| config.relative_step * w).collect();
    let centre: Vec<f64> = (0..dim)
        .map(|i| mode[i].clamp(bounds.lower[i] + steps[i], bounds.upper[i] - steps[i]))
        .collect();
    let displaced = |moves: &[(usize, f64)]| {
        let mut point = centre.clone();
        for &(index, sign) in moves {
            point[index] += sign * steps[index];
        }
        point
    };
    let mut stencil = vec![centre.clone()];
    for i in 0..dim {
        stencil.push(displaced(&[(i, 1.0)]));
        stencil.push(displaced(&[(i, -1.0)]));
    }
    for i in 0..dim {
        for j in i + 1..dim {
            for (si, sj) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                stencil.push(displaced(&[(i, si), (j, sj)]));
            }
        }
    }
    let mut log_densities = vec![f64::NEG_INFINITY; stencil.len()];
    evaluate_batch(target, &stencil, &mut log_densities)?;
    let cost: Vec<f64> = log_densities.iter().map(|v| -v).collect();

    let mut hessian = DMatrix::zeros(dim, dim);
    let mut next = 1 + 2 * dim;
    for i in 0..dim {
        let (plus, minus) = (cost[1 + 2 * i], cost[2 + 2 * i]);
        hessian[(i, i)] = (plus - 2.0 * cost[0] + minus) / (steps[i] * steps[i]);
        for j in i + 1..dim {
            let (pp, pm, mp, mm) = (cost[next], cost[next + 1], cost[next + 2], cost[next + 3]);
            next += 4;
            let value = (pp - pm - mp + mm) / (4.0 * steps[i] * steps[j]);
            hessian[(i, j)] = value;
            hessian[(j, i)] = value;
        }
    }

    let inverse = if hessian.iter().all(|v| v.is_finite()) {
        nalgebra::Cholesky::new(hessian.clone()).map(|cholesky| cholesky.inverse())
    } else {
        None
    };
    let (covariance, source) = match inverse {
        Some(inverse) => (
            (&inverse + inverse.transpose()) * 0.5,
            CovarianceSource::InverseHessian,
        ),
        None => (
            DMatrix::from_diagonal(&DVector::from_iterator(
                dim,
                widths
                    .iter()
                    .map(|w| (config.fallback_sd_fraction * w).powi(2)),
            )),
            CovarianceSource::BoxDiagonal,
        ),
    };
    Ok(LaplaceApproximation {
        mode: mode.to_vec(),
        hessian,
        covariance,
        source,
    })
}

/// Nelder–Mead coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Coefficients {
    reflection: f64,
    expansion: f64,
    contraction: f64,
    shrink: f64,
}

impl Coefficients {
    /// Gao & Han's adaptive coefficients for dimension `dim` (at least 2).
    fn gao_han(dim: usize) -> Self {
        let n = dim.max(2) as f64;
        Self {
            reflection: 1.0,
            expansion: 1.0 + 2.0 / n,
            contraction: 0.75 - 1.0 / (2.0 * n),
            shrink: 1.0 - 1.0 / n,
        }
    }
}

/// A simplex vertex and its cost −log π.
#[derive(Debug, Clone, PartialEq)]
struct Vertex {
    point: Vec<f64>,
    cost: f64,
}

/// Why a simplex search stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Converged,
    BudgetExhausted,
}

/// The best vertex of one simplex search and why the search stopped.
#[derive(Debug)]
struct SearchResult {
    vertex: Vertex,
    outcome: Outcome,
}

/// State shared by the searches of one [`find_map`] call.
struct Search<'a, T: ?Sized> {
    target: &'a T,
    bounds: &'a Bounds,
    config: &'a NelderMeadConfig,
    coefficients: Coefficients,
    evaluations: usize,
}

impl<T: LogDensity + ?Sized> Search<'_, T> {
    /// Costs −log π of `points`, counted against the budget.
    fn costs(&mut self, points: &[Vec<f64>]) -> Result<Vec<f64>, McmcError> {
        let mut log_densities = vec![f64::NEG_INFINITY; points.len()];
        evaluate_batch(self.target, points, &mut log_densities)?;
        self.evaluations += points.len();
        Ok(log_densities.into_iter().map(|v| -v).collect())
    }

    fn cost(&mut self, point: &[f64]) -> Result<f64, McmcError> {
        Ok(self.costs(&[point.to_vec()])?[0])
    }

    /// `from + factor · (towards − from)`, clamped into the box.
    fn along(&self, from: &[f64], towards: &[f64], factor: f64) -> Vec<f64> {
        let mut point: Vec<f64> = from
            .iter()
            .zip(towards)
            .map(|(f, t)| f + factor * (t - f))
            .collect();
        self.bounds.clamp(&mut point);
        point
    }

    /// One Nelder–Mead search from a fresh simplex at `start`, whose cost is
    /// evaluated unless given. Vertex i + 1 moves coordinate i by the initial
    /// step, inward where the step would cross the upper bound.
    fn run(&mut self, start: Vec<f64>, start_cost: Option<f64>) -> Result<SearchResult, McmcError> {
        let dim = self.bounds.dim();
        let widths = self.bounds.widths();
        let needed = dim + usize::from(start_cost.is_none());
        if self.evaluations + needed > self.config.max_evaluations {
            return Ok(SearchResult {
                vertex: Vertex {
                    point: start,
                    cost: start_cost.unwrap_or(f64::INFINITY),
                },
                outcome: Outcome::BudgetExhausted,
            });
        }
        let mut points = Vec::with_capacity(dim + 1);
        if start_cost.is_none() {
            points.push(start.clone());
        }
        for i in 0..dim {
            let mut point = start.clone();
            let step = self.config.initial_step * widths[i];
            point[i] = if start[i] + step <= self.bounds.upper[i] {
                start[i] + step
            } else {
                (start[i] - step).max(self.bounds.lower[i])
            };
            points.push(point);
        }
        let mut costs = self.costs(&points)?;
        if let Some(cost) = start_cost {
            points.insert(0, start);
            costs.insert(0, cost);
        }
        let simplex = points
            .into_iter()
            .zip(costs)
            .map(|(point, cost)| Vertex { point, cost })
            .collect();
        self.iterate(simplex, &widths)
    }

    /// Nelder–Mead iterations on `simplex` until convergence or the budget.
    fn iterate(
        &mut self,
        mut simplex: Vec<Vertex>,
        widths: &[f64],
    ) -> Result<SearchResult, McmcError> {
        let dim = self.bounds.dim();
        let c = self.coefficients;
        loop {
            simplex.sort_by(|a, b| a.cost.total_cmp(&b.cost));
            let outcome = if self.has_converged(&simplex, widths) {
                Some(Outcome::Converged)
            } else if self.evaluations + dim + 2 > self.config.max_evaluations {
                Some(Outcome::BudgetExhausted)
            } else {
                None
            };
            if let Some(outcome) = outcome {
                let vertex = simplex.swap_remove(0);
                return Ok(SearchResult { vertex, outcome });
            }

            let worst = &simplex[dim];
            let centroid: Vec<f64> = (0..dim)
                .map(|k| simplex[..dim].iter().map(|v| v.point[k]).sum::<f64>() / dim as f64)
                .collect();
            let (best_cost, second_worst_cost, worst_cost) =
                (simplex[0].cost, simplex[dim - 1].cost, worst.cost);
            let worst_point = worst.point.clone();

            let reflected = self.along(&centroid, &worst_point, -c.reflection);
            let reflected_cost = self.cost(&reflected)?;
            let replacement = if reflected_cost < best_cost {
                let expanded = self.along(&centroid, &reflected, c.expansion);
                let expanded_cost = self.cost(&expanded)?;
                Some(if expanded_cost < reflected_cost {
                    Vertex {
                        point: expanded,
                        cost: expanded_cost,
                    }
                } else {
                    Vertex {
                        point: reflected,
                        cost: reflected_cost,
                    }
                })
            } else if reflected_cost < second_worst_cost {
                Some(Vertex {
                    point: reflected,
                    cost: reflected_cost,
                })
            } else if reflected_cost < worst_cost {
                let contracted = self.along(&centroid, &reflected, c.contraction);
                let contracted_cost = self.cost(&contracted)?;
                (contracted_cost <= reflected_cost).then_some(Vertex {
                    point: contracted,
                    cost: contracted_cost,
                })
            } else {
                let contracted = self.along(&centroid, &worst_point, c.contraction);
                let contracted_cost = self.cost(&contracted)?;
                (contracted_cost < worst_cost).then_some(Vertex {
                    point: contracted,
                    cost: contracted_cost,
                })
            };

            match replacement {
                Some(vertex) => simplex[dim] = vertex,
                None => {
                    let best_point = simplex[0].point.clone();
                    let shrunk: Vec<Vec<f64>> = simplex[1..]
                        .iter()
                        .map(|v| self.along(&best_point, &v.point, c.shrink))
                        .collect();
                    let costs = self.costs(&shrunk)?;
                    for ((vertex, point), cost) in simplex[1..].iter_mut().zip(shrunk).zip(costs) {
                        *vertex = Vertex { point, cost };
                    }
                }
            }
        }
    }

    /// Whether the sorted simplex meets both tolerances.
    fn has_converged(&self, simplex: &[Vertex], widths: &[f64]) -> bool {
        let best = &simplex[0];
        simplex[1..].iter().all(|vertex| {
            (vertex.cost - best.cost).abs() <= self.config.f_tolerance
                && vertex
                    .point
                    .iter()
                    .zip(&best.point)
                    .zip(widths)
                    .all(|((v, b), w)| (v - b).abs() <= self.config.x_tolerance * w)
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use crate::identify::mcmc::test_support::GaussianTarget;
    use std::cell::RefCell;

    /// −f as a log density, with a record of every evaluated point.
    struct Negated<F: Fn(&[f64]) -> f64> {
        dim: usize,
        cost: F,
        evaluated: RefCell<Vec<Vec<f64>>>,
    }

    impl<F: Fn(&[f64]) -> f64> Negated<F> {
        fn new(dim: usize, cost: F) -> Self {
            Self {
                dim,
                cost,
                evaluated: RefCell::new(Vec::new()),
            }
        }
    }

    impl<F: Fn(&[f64]) -> f64> LogDensity for Negated<F> {
        fn dim(&self) -> usize {
            self.dim
        }
        fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
            self.evaluated.borrow_mut().extend(thetas.iter().cloned());
            for (theta, value) in thetas.iter().zip(out.iter_mut()) {
                *value = -(self.cost)(theta);
            }
        }
    }

    fn rosenbrock(x: &[f64]) -> f64 {
        (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2)
    }

    #[test]
    fn gao_han_coefficients() {
        let six = Coefficients::gao_han(6);
        assert_eq!(six.reflection, 1.0);
        assert!((six.expansion - 4.0 / 3.0).abs() < 1e-15);
        assert!((six.contraction - (0.75 - 1.0 / 12.0)).abs() < 1e-15);
        assert!((six.shrink - 5.0 / 6.0).abs() < 1e-15);
        // One dimension uses the standard coefficients.
        assert_eq!(Coefficients::gao_han(1), Coefficients::gao_han(2));
        assert_eq!(Coefficients::gao_han(2).expansion, 2.0);
        assert_eq!(Coefficients::gao_han(2).shrink, 0.5);
    }

    #[test]
    fn finds_the_bounded_rosenbrock_minimum() {
        let target = Negated::new(2, rosenbrock);
        let bounds = Bounds::new(vec![-2.0, -1.0], vec![2.0, 3.0]).unwrap();
        let estimate =
            find_map(&target, &bounds, &[-1.5, 2.5], &NelderMeadConfig::default()).unwrap();
        assert!(estimate.converged);
        assert!(
            (estimate.theta[0] - 1.0).abs() < 1e-6,
            "{:?}",
            estimate.theta
        );
        assert!(
            (estimate.theta[1] - 1.0).abs() < 1e-6,
            "{:?}",
            estimate.theta
        );
        assert!(estimate.log_density > -1e-10);
        assert!(estimate.evaluations <= NelderMeadConfig::default().max_evaluations);
        assert!(target.evaluated.borrow().iter().all(|p| bounds.contains(p)));
    }

    #[test]
    fn rosenbrock_with_the_minimum_cut_off_ends_on_the_bound() {
        // With x₀ ≤ 0.5 the constrained minimum is (0.5, 0.25).
        let target = Negated::new(2, rosenbrock);
        let bounds = Bounds::new(vec![-2.0, -1.0], vec![0.5, 3.0]).unwrap();
        let estimate =
            find_map(&target, &bounds, &[-1.5, 2.5], &NelderMeadConfig::default()).unwrap();
        assert!(
            (estimate.theta[0] - 0.5).abs() < 1e-8,
            "{:?}",
            estimate.theta
        );
        assert!(
            (estimate.theta[1] - 0.25).abs() < 1e-6,
            "{:?}",
            estimate.theta
        );
        assert!(target.evaluated.borrow().iter().all(|p| bounds.contains(p)));
    }

    #[test]
    fn finds_a_six_dimensional_quadratic_minimum_with_an_active_bound() {
        // f(x) = ½ (x − c)ᵀ Q (x − c) with c₀ = 1.5 outside the box
        // [−1, 1]⁶. On the face x₀ = 1 the minimiser of the rest solves
        // Q_rr (x_r − c_r) = −Q_r0 (1 − c₀), and the gradient there points
        // out of the box, so it is the constrained minimum.
        let dim = 6;
        let q = DMatrix::from_fn(dim, dim, |i, j| {
            if i == j {
                2.0 + i as f64
            } else {
                0.5 / (1.0 + (i as f64 - j as f64).abs())
            }
        });
        let c = DVector::from_vec(vec![1.5, 0.2, -0.3, 0.4, -0.5, 0.1]);
        let q_rr = q.view((1, 1), (dim - 1, dim - 1)).clone_owned();
        let q_r0 = q.view((1, 0), (dim - 1, 1)).clone_owned();
        let shift = q_rr.clone().lu().solve(&(q_r0 * -(1.0 - c[0]))).unwrap();
        let mut expected = vec![1.0];
        expected.extend((0..dim - 1).map(|k| c[k + 1] + shift[k]));
        let gradient_0: f64 = (0..dim).map(|j| q[(0, j)] * (expected[j] - c[j])).sum();
        assert!(gradient_0 < 0.0, "the bound must be active");

        let q_for_cost = q.clone();
        let c_for_cost = c.clone();
        let target = Negated::new(dim, move |x: &[f64]| {
            let d =
                DVector::from_iterator(dim, x.iter().zip(c_for_cost.iter()).map(|(a, b)| a - b));
            0.5 * (d.transpose() * &q_for_cost * &d)[(0, 0)]
        });
        let bounds = Bounds::new(vec![-1.0; dim], vec![1.0; dim]).unwrap();
        let estimate = find_map(
            &target,
            &bounds,
            &vec![0.0; dim],
            &NelderMeadConfig::default(),
        )
        .unwrap();
        assert!(estimate.converged);
        for (found, wanted) in estimate.theta.iter().zip(&expected) {
            assert!(
                (found - wanted).abs() < 1e-5,
                "{:?} vs {expected:?}",
                estimate.theta
            );
        }
        assert!(target.evaluated.borrow().iter().all(|p| bounds.contains(p)));
    }

    #[test]
    fn the_evaluation_budget_is_never_exceeded() {
        let target = Negated::new(2, rosenbrock);
        let bounds = Bounds::new(vec![-2.0, -1.0], vec![2.0, 3.0]).unwrap();
        let config = NelderMeadConfig {
            max_evaluations: 40,
            ..NelderMeadConfig::default()
        };
        let estimate = find_map(&target, &bounds, &[-1.5, 2.5], &config).unwrap();
        assert!(!estimate.converged);
        assert!(estimate.evaluations <= 40);
        assert_eq!(target.evaluated.borrow().len(), estimate.evaluations);
        assert!(estimate.log_density > -rosenbrock(&[-1.5, 2.5]));
    }

    #[test]
    fn the_search_is_deterministic() {
        let bounds = Bounds::new(vec![-2.0, -1.0], vec![2.0, 3.0]).unwrap();
        let a = find_map(
            &Negated::new(2, rosenbrock),
            &bounds,
            &[0.3, 0.3],
            &NelderMeadConfig::default(),
        )
        .unwrap();
        let b = find_map(
            &Negated::new(2, rosenbrock),
            &bounds,
            &[0.3, 0.3],
            &NelderMeadConfig::default(),
        )
        .unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn a_target_with_no_finite_value_is_an_error() {
        let target = Negated::new(2, |_: &[f64]| f64::INFINITY);
        let bounds = Bounds::new(vec![0.0, 0.0], vec![1.0, 1.0]).unwrap();
        let config = NelderMeadConfig {
            max_evaluations: 100,
            ..NelderMeadConfig::default()
        };
        assert_eq!(
            find_map(&target, &bounds, &[0.5, 0.5], &config),
            Err(McmcError::NoFiniteLogDensity)
        );
    }

    #[test]
    fn invalid_arguments_are_rejected() {
        assert!(matches!(
            Bounds::new(vec![0.0, 1.0], vec![1.0, 1.0]),
            Err(McmcError::InvalidBounds { index: 1, .. })
        ));
        assert!(Bounds::new(vec![0.0], vec![f64::INFINITY]).is_err());
        assert_eq!(Bounds::new(vec![], vec![]), Err(McmcError::ZeroDimension));
        let bounds = Bounds::new(vec![0.0, 0.0], vec![1.0, 1.0]).unwrap();
        let target = Negated::new(2, rosenbrock);
        assert_eq!(
            find_map(&target, &bounds, &[0.5, 1.5], &NelderMeadConfig::default()),
            Err(McmcError::OutsideBounds { index: 1 })
        );
        let tiny_budget = NelderMeadConfig {
            max_evaluations: 5,
            ..NelderMeadConfig::default()
        };
        assert!(find_map(&target, &bounds, &[0.5, 0.5], &tiny_budget).is_err());
    }

    #[test]
    fn laplace_covariance_of_a_gaussian_is_its_covariance() {
        let covariance =
            DMatrix::from_row_slice(3, 3, &[2.0, 0.8, -0.3, 0.8, 1.0, 0.2, -0.3, 0.2, 0.5]);
        let mean = vec![0.5, -1.0, 2.0];
        let target = GaussianTarget::new(mean.clone(), covariance.clone());
        let bounds = Bounds::new(vec![-10.0; 3], vec![10.0; 3]).unwrap();
        let estimate = find_map(&target, &bounds, &[0.0; 3], &NelderMeadConfig::default()).unwrap();
        for (found, wanted) in estimate.theta.iter().zip(&mean) {
            assert!((found - wanted).abs() < 1e-5);
        }
        let laplace =
            laplace_approximation(&target, &bounds, &estimate.theta, &HessianConfig::default())
                .unwrap();
        assert_eq!(laplace.source, CovarianceSource::InverseHessian);
        for i in 0..3 {
            for j in 0..3 {
                let scale = (covariance[(i, i)] * covariance[(j, j)]).sqrt();
                let error = (laplace.covariance[(i, j)] - covariance[(i, j)]).abs() / scale;
                assert!(error < 1e-3, "entry ({i}, {j}) off by {error}");
            }
        }
    }

    #[test]
    fn laplace_stencil_stays_inside_the_box_at_an_active_bound() {
        let covariance = DMatrix::from_row_slice(2, 2, &[1.0, 0.3, 0.3, 0.5]);
        let target = GaussianTarget::new(vec![2.0, 0.0], covariance.clone())
            .with_box(vec![-1.0, -1.0], vec![1.0, 1.0]);
        let bounds = Bounds::new(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap();
        let laplace =
            laplace_approximation(&target, &bounds, &[1.0, 0.3], &HessianConfig::default())
                .unwrap();
        assert_eq!(laplace.source, CovarianceSource::InverseHessian);
        assert!((&laplace.covariance - &covariance).amax() < 1e-4);
    }

    #[test]
    fn laplace_falls_back_to_the_box_diagonal() {
        // A saddle: the Hessian is indefinite.
        let target = Negated::new(2, |x: &[f64]| x[0] * x[0] - x[1] * x[1]);
        let bounds = Bounds::new(vec![-1.0, -2.0], vec![1.0, 2.0]).unwrap();
        let laplace =
            laplace_approximation(&target, &bounds, &[0.0, 0.0], &HessianConfig::default())
                .unwrap();
        assert_eq!(laplace.source, CovarianceSource::BoxDiagonal);
        assert!((laplace.covariance[(0, 0)] - 0.04).abs() < 1e-15);
        assert!((laplace.covariance[(1, 1)] - 0.16).abs() < 1e-15);
        assert_eq!(laplace.covariance[(0, 1)], 0.0);
        assert!((laplace.hessian[(1, 1)] + 2.0).abs() < 1e-6);
    }
}
