//! The posterior's mode (MAP) by Levenberg–Marquardt on the weighted residuals, and the
//! Laplace (Gauss–Newton) covariance there: the samplers' starting point and first proposal.
//!
//! Within the prior's box the log posterior is `Σ_c −(w_c·n_c/2)·ln SS_c(θ)`. Its stationary
//! points are those of the weighted least squares `Σ_c (w_c·n_c/SS_c)·SS_c(θ)` with the
//! weights held at the current SS_c (iteratively reweighted least squares), so each step is
//! a Gauss–Newton step on the residuals scaled by `√(w_c·n_c/SS_c) = √w_c/σ̂_c`, damped as
//! Marquardt (1963) with Nielsen's (1999) update of the damping, and kept in the box. The
//! Jacobian is by forward differences in θ. The Gauss–Newton Hessian `JᵀJ` of the scaled
//! residuals at the mode is the inverse of the Laplace covariance.

use nalgebra::{DMatrix, DVector};
use teleop_common::config::{self, Invalid, Validate};

use super::posterior::Posterior;
use super::replay::{self, N_CHANNELS};
use crate::parallel::MapInto;

/// Settings of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSettings {
    /// Most Jacobian evaluations (iterations that improved).
    pub max_iterations: usize,
    /// Forward-difference step in θ (a relative step of the parameter).
    pub fd_step: f64,
    /// Stop when an accepted step improves the log posterior by less than this.
    pub tol_log_post: f64,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            max_iterations: 400,
            fd_step: 1e-5,
            tol_log_post: 1e-3,
        }
    }
}

impl Validate for FitSettings {
    fn validate(&self) -> Result<(), Invalid> {
        if self.max_iterations == 0 {
            return Err(Invalid::new("max_iterations", "must be at least 1"));
        }
        config::positive("fd_step", self.fd_step)?;
        config::positive("tol_log_post", self.tol_log_post)
    }
}

/// The fit's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The mode in θ.
    pub theta: Vec<f64>,
    /// The log posterior there.
    pub log_post: f64,
    /// The Laplace covariance of θ there (from the Gauss–Newton Hessian; regularised when
    /// singular, see `singular`).
    pub covariance: DMatrix<f64>,
    /// Whether `JᵀJ` had to be regularised (some direction the data do not constrain).
    pub singular: bool,
    /// Accepted iterations.
    pub iterations: usize,
    /// Log-posterior evaluations spent (each replays every experiment).
    pub evaluations: usize,
}

/// Residual vector of θ: every channel of every experiment, scaled by `scale[c]`, the
/// position's about its mean per experiment (as [`replay::sums_of_squares`]); `None` when a
/// replay diverges.
fn residuals(post: &Posterior<'_>, theta: &[f64], scale: &[f64; N_CHANNELS]) -> Option<Vec<f64>> {
    let params = post.params(theta);
    let n: usize = post.data().iter().map(|d| d.len()).sum();
    let mut out = Vec::with_capacity(n * N_CHANNELS);
    for d in post.data() {
        let model = replay::model_for(&params, d, post.substeps());
        let start = out.len();
        let ok = replay::replay(&model, d, |k, s| {
            out.push(scale[0] * (s.x_m() - d.x_m[k]));
            out.push(scale[1] * (s.p1_pa() - d.p1_pa[k]));
            out.push(scale[2] * (s.p2_pa() - d.p2_pa[k]));
            out.push(scale[3] * (s.us_v() - d.us_v[k]));
        });
        if !ok {
            return None;
        }
        // The position's offset is profiled out, as in the likelihood.
        {
            let n = (out.len() - start) / N_CHANNELS;
            let mean = out[start..].iter().step_by(N_CHANNELS).sum::<f64>() / n.max(1) as f64;
            for v in out[start..].iter_mut().step_by(N_CHANNELS) {
                *v -= mean;
            }
        }
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// The per-channel scale √(w_c·n_c/SS_c) of residuals `r` (channel-interleaved) at weights `w`.
fn scales(r: &[f64], w: &[f64; N_CHANNELS]) -> [f64; N_CHANNELS] {
    let mut ss = [0.0; N_CHANNELS];
    for chunk in r.chunks_exact(N_CHANNELS) {
        for c in 0..N_CHANNELS {
            ss[c] += chunk[c] * chunk[c];
        }
    }
    let n = (r.len() / N_CHANNELS).max(1) as f64;
    let mut s = [0.0; N_CHANNELS];
    for c in 0..N_CHANNELS {
        s[c] = (w[c] * n / ss[c].max(f64::MIN_POSITIVE)).sqrt();
    }
    s
}

/// The Jacobian of the scaled residuals at θ (one column per parameter, forward differences
/// inward from the box's upper face), the columns replayed in one batch on the posterior's
/// runner; the column of a diverged replay is zero.
fn jacobian(
    post: &Posterior<'_>,
    theta: &[f64],
    r0: &[f64],
    scale: &[f64; N_CHANNELS],
    step: f64,
) -> DMatrix<f64> {
    let d = theta.len();
    let (_, hi) = post.bounds();
    let steps: Vec<f64> = (0..d)
        .map(|j| {
            if theta[j] + step <= hi[j] {
                step
            } else {
                -step
            }
        })
        .collect();
    let mut cols: Vec<Option<Vec<f64>>> = vec![None; d];
    post.runner().map_into(&mut cols, &|j| {
        let mut t = theta.to_vec();
        t[j] += steps[j];
        residuals(post, &t, scale)
    });
    let m = r0.len();
    let mut jac = DMatrix::<f64>::zeros(m, d);
    for (j, col) in cols.into_iter().enumerate() {
        if let Some(rj) = col {
            for i in 0..m {
                jac[(i, j)] = (rj[i] - r0[i]) / steps[j];
            }
        }
    }
    jac
}

/// Sums of squares per channel of channel-interleaved residuals.
fn channel_ss(r: &[f64]) -> [f64; N_CHANNELS] {
    let mut ss = [0.0; N_CHANNELS];
    for chunk in r.chunks_exact(N_CHANNELS) {
        for c in 0..N_CHANNELS {
            ss[c] += chunk[c] * chunk[c];
        }
    }
    ss
}

/// The damped Gauss–Newton step −(A + μ·diag A)⁻¹ g (Marquardt's damping, relative to the
/// diagonal); `None` when the damped matrix is not positive definite.
fn damped_step(a: &DMatrix<f64>, g: &DVector<f64>, mu: f64) -> Option<DVector<f64>> {
    let mut m = a.clone();
    for j in 0..a.nrows() {
        m[(j, j)] += mu * a[(j, j)].max(1e-300);
    }
    let chol = m.cholesky()?;
    Some(chol.solve(&(-g)))
}

/// The gain ratio of a step: the actual decrease `f_old − f_new` over the decrease the
/// quadratic model (gradient `g`, matrix `a`) predicted for `step`; 0 when it predicted none.
fn gain_ratio(
    f_old: f64,
    f_new: f64,
    step: &DVector<f64>,
    g: &DVector<f64>,
    a: &DMatrix<f64>,
) -> f64 {
    let predicted = -(step.dot(g)) - 0.5 * (step.transpose() * a * step)[(0, 0)];
    if predicted > 0.0 {
        (f_old - f_new) / predicted
    } else {
        0.0
    }
}

/// The Laplace covariance from the Jacobian at the mode: (JᵀJ + RᵀR)⁻¹ with the Gaussian
/// prior's RᵀR when there is one; and whether JᵀJ + RᵀR was singular.
fn laplace_covariance(
    jac: &DMatrix<f64>,
    prior_rr: Option<&DMatrix<f64>>,
    lo: &[f64],
    hi: &[f64],
) -> (DMatrix<f64>, bool) {
    let mut h = jac.transpose() * jac;
    if let Some(rr) = prior_rr {
        h += rr;
    }
    invert_spd(&h, lo, hi)
}

/// Finds the posterior's mode from `start` (clamped into the box); `None` when the model
/// diverges at the start.
pub fn fit_map(post: &Posterior<'_>, start: &[f64], settings: &FitSettings) -> Option<Fit> {
    let d = post.dim();
    let (lo, hi) = post.bounds();
    let clamp = |t: &mut [f64]| {
        for j in 0..d {
            t[j] = t[j].clamp(lo[j], hi[j]);
        }
    };
    let w = post.weights();
    let mut theta = start.to_vec();
    clamp(&mut theta);
    let mut raw = residuals(post, &theta, &[1.0; N_CHANNELS])?;
    let mut evaluations = 1;
    let mut lp = post.log_posterior_from_ss(&channel_ss(&raw)) + post.log_gaussian_prior(&theta);
    // A Gaussian prior adds its residuals R(θ − m), with the constant Jacobian R.
    let prior_rr = post
        .gaussian_prior()
        .map(|g| g.root().transpose() * g.root());
    let prior_g = |t: &[f64]| {
        post.gaussian_prior()
            .map(|g| g.root().transpose() * g.residuals(t))
    };
    let prior_f = |t: &[f64]| -post.log_gaussian_prior(t);
    let mut scale = scales(&raw, &w);
    let mut r = raw.clone();
    rescale(&mut r, &scale);
    // Marquardt's damping, relative to diag(JᵀJ); Nielsen's update.
    let mut mu = 1e-3;
    let mut nu = 2.0;
    let mut iterations = 0;
    let mut jac = jacobian(post, &theta, &r, &scale, settings.fd_step);
    evaluations += d;
    while iterations < settings.max_iterations {
        let rv = DVector::from_column_slice(&r);
        let mut a = jac.transpose() * &jac;
        let mut g = jac.transpose() * &rv;
        if let (Some(rr), Some(pg)) = (&prior_rr, prior_g(&theta)) {
            a += rr;
            g += pg;
        }
        let Some(delta) = damped_step(&a, &g, mu) else {
            mu *= nu;
            nu *= 2.0;
            continue;
        };
        let mut cand: Vec<f64> = theta.iter().zip(delta.iter()).map(|(t, s)| t + s).collect();
        clamp(&mut cand);
        let step: DVector<f64> =
            DVector::from_iterator(d, cand.iter().zip(&theta).map(|(c, t)| c - t));
        let cand_raw = residuals(post, &cand, &[1.0; N_CHANNELS]);
        evaluations += 1;
        let accepted = cand_raw.and_then(|cr| {
            let lp_new =
                post.log_posterior_from_ss(&channel_ss(&cr)) + post.log_gaussian_prior(&cand);
            (lp_new.is_finite() && lp_new > lp).then_some((cr, lp_new))
        });
        match accepted {
            Some((cr, lp_new)) => {
                // Gain ratio: actual over predicted decrease of ½‖r‖² at the old scale.
                let mut r_old_scale = cr.clone();
                rescale(&mut r_old_scale, &scale);
                let f_old = 0.5 * rv.norm_squared() + prior_f(&theta);
                let f_new = 0.5 * r_old_scale.iter().map(|v| v * v).sum::<f64>() + prior_f(&cand);
                let rho = gain_ratio(f_old, f_new, &step, &g, &a);
                mu *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
                let gain = lp_new - lp;
                theta = cand;
                lp = lp_new;
                raw = cr;
                scale = scales(&raw, &w);
                r = raw.clone();
                rescale(&mut r, &scale);
                iterations += 1;
                if gain < settings.tol_log_post {
                    break;
                }
                jac = jacobian(post, &theta, &r, &scale, settings.fd_step);
                evaluations += d;
            }
            None => {
                mu *= nu;
                nu *= 2.0;
                if mu > 1e12 {
                    break;
                }
            }
        }
    }
    // The Laplace covariance at the mode from a fresh Jacobian.
    let jac = jacobian(post, &theta, &r, &scale, settings.fd_step);
    evaluations += d;
    let (covariance, singular) = laplace_covariance(&jac, prior_rr.as_ref(), lo, hi);
    Some(Fit {
        theta,
        log_post: lp,
        covariance,
        singular,
        iterations,
        evaluations,
    })
}

fn rescale(r: &mut [f64], scale: &[f64; N_CHANNELS]) {
    for chunk in r.chunks_exact_mut(N_CHANNELS) {
        for c in 0..N_CHANNELS {
            chunk[c] *= scale[c];
        }
    }
}

/// The inverse of a symmetric positive semi-definite `h`, regularised by a ridge of the
/// prior's precision (a uniform prior of width w has variance w²/12) where `h` is singular:
/// returns it and whether the ridge was needed.
fn invert_spd(h: &DMatrix<f64>, lo: &[f64], hi: &[f64]) -> (DMatrix<f64>, bool) {
    let d = h.nrows();
    if let Some(c) = h.clone().cholesky() {
        let inv = c.inverse();
        if inv.iter().all(|v| v.is_finite()) {
            return (inv, false);
        }
    }
    let mut m = h.clone();
    for j in 0..d {
        let w = hi[j] - lo[j];
        m[(j, j)] += 12.0 / (w * w);
    }
    match m.cholesky() {
        Some(c) => (c.inverse(), true),
        None => {
            let mut diag = DMatrix::<f64>::zeros(d, d);
            for j in 0..d {
                let w = hi[j] - lo[j];
                diag[(j, j)] = w * w / 12.0;
            }
            (diag, true)
        }
    }
}

/// The residuals at θ scaled by the posterior's weights and profiled σ, the scale, and their
/// Jacobian; `None` when a replay diverges.
fn scaled_jacobian(
    post: &Posterior<'_>,
    theta: &[f64],
    fd_step: f64,
) -> Option<(Vec<f64>, [f64; N_CHANNELS], DMatrix<f64>)> {
    let raw = residuals(post, theta, &[1.0; N_CHANNELS])?;
    let scale = scales(&raw, &post.weights());
    let mut r = raw;
    rescale(&mut r, &scale);
    let jac = jacobian(post, theta, &r, &scale, fd_step);
    Some((r, scale, jac))
}

/// The two curvatures of the log posterior at θ that a misspecified model needs
/// (Godambe's information): the Gauss–Newton Hessian `H = JᵀJ` of the scaled residuals, and
/// the long-run covariance `V` of the score, the sum over the experiments (taken as
/// independent) of each one's overlapping-batch-means estimate with batches of
/// `batch_len` samples (Flegal & Jones 2010):
/// `V_e = n_e / (b·(n_e − b + 1)) · Σ_t S_t S_tᵀ`, `S_t` the score summed over samples
/// `t..t+b` and the four channels. When the model is right and its errors white, `V ≈ H`;
/// model error correlated in time makes `V` the larger. `None` when a replay diverges.
pub fn score_curvatures(
    post: &Posterior<'_>,
    theta: &[f64],
    batch_len: usize,
    fd_step: f64,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let d = theta.len();
    let (r, _, jac) = scaled_jacobian(post, theta, fd_step)?;
    let h = jac.transpose() * &jac;
    // Per sample t, the score g_t = Σ_c ρ_ct ∂ρ_ct/∂θ (its sign does not matter here).
    let mut v = DMatrix::<f64>::zeros(d, d);
    let mut row = 0;
    for e in post.data() {
        let n = e.len();
        let mut g = DMatrix::<f64>::zeros(n, d);
        for t in 0..n {
            for c in 0..N_CHANNELS {
                let i = (row + t) * N_CHANNELS + c;
                for j in 0..d {
                    g[(t, j)] += r[i] * jac[(i, j)];
                }
            }
        }
        row += n;
        let b = batch_len.clamp(1, n.max(1));
        let mut sum = DVector::<f64>::zeros(d);
        for t in 0..b {
            sum += g.row(t).transpose();
        }
        let mut acc = &sum * sum.transpose();
        for t in b..n {
            sum += g.row(t).transpose();
            sum -= g.row(t - b).transpose();
            acc += &sum * sum.transpose();
        }
        v += acc * (n as f64 / (b as f64 * (n - b + 1) as f64));
    }
    Some((h, v))
}

/// The uncertainty of one held supply, carried to the MAP.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldSupply {
    /// Index of the experiment in the posterior's data.
    pub experiment: usize,
    /// The mean of its supply readings, the replay's input \[Pa\].
    pub mean_pa: f64,
    /// That mean's standard error `σ_ps·√(τ_ps/n)` \[Pa\].
    pub sd_pa: f64,
    /// `s_e·G_e`: the MAP's shift in θ per standard error of this supply.
    pub direction: DVector<f64>,
}

/// The uncertainty of held supplies, carried to the MAP to first order (the two-step
/// correction of Murphy & Topel 1985). An experiment at a held supply
/// ([`replay::supply_held`]) is replayed at the mean of its supply readings, which is off
/// the true supply by about `s_e = σ_ps·√(τ_ps/n)`, σ_ps and τ_ps the readings' spread and
/// integrated autocorrelation time. At a posterior as narrow as 1 kHz data give, that error
/// moves the MAP by more than its own sd. With `G_e = −H⁻¹ Jᵀ ∂r/∂ps_e` the MAP's
/// sensitivity to experiment e's supply (one replay per experiment at a shifted supply), the
/// covariance it adds is `Σ_e s_e² G_e G_eᵀ`. Empty when no experiment has a held supply;
/// `None` when a replay diverges or `H` is singular.
pub fn held_supplies(post: &Posterior<'_>, theta: &[f64], fd_step: f64) -> Option<Vec<HeldSupply>> {
    let mut out = Vec::new();
    if !post.data().iter().any(replay::supply_held) {
        return Some(out);
    }
    let (r, scale, jac) = scaled_jacobian(post, theta, fd_step)?;
    let h_inv = (jac.transpose() * &jac).cholesky()?.inverse();
    for (e, exp) in post.data().iter().enumerate() {
        if !replay::supply_held(exp) || exp.ps_pa.len() < 2 {
            continue;
        }
        let n = exp.ps_pa.len() as f64;
        let mean = exp.ps_pa.iter().sum::<f64>() / n;
        let centred: Vec<f64> = exp.ps_pa.iter().map(|v| v - mean).collect();
        let var = centred.iter().map(|v| v * v).sum::<f64>() / (n - 1.0);
        let tau = super::mcmc::diagnostics::integrated_autocorr_time(&[centred])
            .ok()
            .map(|t| t.tau)
            .filter(|t| t.is_finite())
            .unwrap_or(1.0)
            .max(1.0);
        let sd_pa = (var * tau / n).sqrt();
        let step = (mean.abs() * 1e-5).max(1.0);
        let mut shifted = post.data().to_vec();
        shifted[e].ps_pa.iter_mut().for_each(|v| *v += step);
        let r_e = residuals(&post.over(&shifted), theta, &scale)?;
        let dr = DVector::from_iterator(r.len(), r_e.iter().zip(&r).map(|(a, b)| (a - b) / step));
        let g_e = -(&h_inv * (jac.transpose() * dr));
        out.push(HeldSupply {
            experiment: e,
            mean_pa: mean,
            sd_pa,
            direction: g_e * sd_pa,
        });
    }
    Some(out)
}

/// The covariance [`held_supplies`] adds: `Σ_e direction_e direction_eᵀ`.
pub fn held_supply_covariance(supplies: &[HeldSupply], dim: usize) -> DMatrix<f64> {
    let mut out = DMatrix::<f64>::zeros(dim, dim);
    for s in supplies {
        out += &s.direction * s.direction.transpose();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulics::HydraulicParams;
    use crate::identify::ExperimentData;
    use crate::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
    use crate::parallel::Serial;
    use crate::plant::RigConfig;

    /// Two experiments of `seconds` on the default emulated rig, the nominal parameters and the
    /// rig's true ones.
    fn data(seconds: f64, seed: u64) -> (HydraulicParams, Vec<ExperimentData>, HydraulicParams) {
        let nominal = HydraulicParams::default();
        let settings = ExperimentSettings {
            duration_s: seconds,
            ..ExperimentSettings::default()
        };
        let mut truth = nominal.clone();
        let d = EXPERIMENTS[..2]
            .iter()
            .map(|spec| {
                let mut rig = experiment::emulated_rig(
                    spec,
                    &settings,
                    &nominal,
                    &RigConfig::default(),
                    seed,
                );
                truth = rig.model().params().clone();
                experiment::run(spec, &settings, &mut rig, nominal.supply.pt_pa, seed).unwrap()
            })
            .collect();
        (nominal, d, truth)
    }

    /// The first-order direction of a held supply is what it claims: refitting the MAP with
    /// that experiment's supply readings shifted by one standard error moves it by
    /// `direction` (to within the linearisation, 10 % of its norm); the standard error is the
    /// readings' σ/√n for white sensor noise; data without `supply = held` carry none.
    #[test]
    fn a_held_supply_moves_the_map_as_its_direction_says() {
        let (nominal, data, _) = data(1.5, 7);
        let mut post = Posterior::new(&nominal, &data, 2, &Serial).unwrap();
        post.set_weights([0.5; N_CHANNELS]);
        let settings = FitSettings::default();
        let map = fit_map(&post, &post.theta_of(&nominal), &settings).unwrap();
        let supplies = held_supplies(&post, &map.theta, settings.fd_step).unwrap();
        assert_eq!(supplies.len(), 2);
        let s = &supplies[0];
        let n = data[0].len() as f64;
        let white = 2e4 / n.sqrt();
        assert!(
            (s.sd_pa / white - 1.0).abs() < 0.3,
            "sd {} Pa vs {white} Pa",
            s.sd_pa
        );
        let mut shifted = data.clone();
        shifted[0].ps_pa.iter_mut().for_each(|v| *v += s.sd_pa);
        let moved_post = post.over(&shifted);
        let moved = fit_map(&moved_post, &map.theta, &settings).unwrap();
        let actual = DVector::from_iterator(
            map.theta.len(),
            moved.theta.iter().zip(&map.theta).map(|(a, b)| a - b),
        );
        let err = (&actual - &s.direction).norm();
        assert!(
            err < 0.1 * s.direction.norm(),
            "moved {actual:.3e}, predicted {:.3e}",
            s.direction
        );
        let cov = held_supply_covariance(&supplies, map.theta.len());
        assert!(
            (cov.trace()
                - supplies
                    .iter()
                    .map(|s| s.direction.norm_squared())
                    .sum::<f64>())
            .abs()
                < 1e-18
        );

        let mut unheld = data.clone();
        for d in &mut unheld {
            d.meta.remove("supply");
        }
        let post2 = post.over(&unheld);
        assert!(
            held_supplies(&post2, &map.theta, settings.fd_step)
                .unwrap()
                .is_empty()
        );
    }

    /// The information-matrix equality: where the model is exact and the errors white (the
    /// true parameters, a rig started at rest at a held supply that the replay is given
    /// exactly), the score's covariance V equals the Hessian H, diagonal by diagonal within
    /// the sampling error; model error that is constant over an experiment (a wrong mass)
    /// makes V larger than H over long batches.
    #[test]
    fn the_score_covariance_equals_the_hessian_where_the_model_is_right() {
        let (nominal, mut data, truth) = data(1.5, 11);
        for d in &mut data {
            let ps = truth.supply.ps_pa * d.meta["supply_fraction"].parse::<f64>().unwrap();
            d.ps_pa.iter_mut().for_each(|v| *v = ps);
        }
        let post = Posterior::new(&nominal, &data, 10, &Serial).unwrap();
        let t0 = post.theta_of(&truth);
        let (h, v) = score_curvatures(&post, &t0, 1, 1e-5).unwrap();
        let ratios: Vec<f64> = (0..h.nrows()).map(|j| v[(j, j)] / h[(j, j)]).collect();
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        assert!((mean - 1.0).abs() < 0.15, "V/H diagonals {ratios:.2?}");
        assert!(
            ratios.iter().all(|r| (0.5..2.0).contains(r)),
            "{ratios:.2?}"
        );

        let mut wrong = truth.clone();
        wrong.cylinder.mass_kg *= 1.001;
        let tw = post.theta_of(&wrong);
        let (hw, vw) = score_curvatures(&post, &tw, 500, 1e-5).unwrap();
        let j = post
            .keys()
            .iter()
            .position(|k| k == "cylinder.mass_kg")
            .unwrap();
        assert!(
            vw[(j, j)] > 3.0 * hw[(j, j)],
            "V {} vs H {}",
            vw[(j, j)],
            hw[(j, j)]
        );
    }
}
