//! The posterior of the identified parameters given the experiments.
//!
//! - θ holds the natural logarithms of the identified parameters (the plant file's `[ranges]`
//!   keys, in their order), so that ±30 % is symmetric and every value stays positive.
//! - Prior: log-uniform within each range, i.e. uniform in θ; −∞ outside.
//! - Likelihood: independent Gaussian errors per measured channel c (x, p1, p2, us) with an
//!   unknown σ_c common to every experiment, the model replayed open loop from the measured
//!   initial state; the position's offset per experiment is profiled out
//!   ([`replay::sums_of_squares`]). With Jeffreys' prior p(σ_c) ∝ 1/σ_c, σ_c integrates out in closed form:
//!   `∫ σ^−n exp(−SS/2σ²) dσ/σ ∝ SS^(−n/2)`, so
//!   `log p(θ | y) = Σ_c −(w_c·n_c/2)·ln SS_c(θ) + const`.
//!   σ_c's posterior given θ is the inverse gamma `σ_c² | θ ~ InvGamma(w_c·n_c/2, w_c·SS_c/2)`
//!   (mcmcstat's Gibbs step), from which the reported σ come.
//! - Errors at 1 kHz are autocorrelated wherever the model is not exact (and the sensors'
//!   quantisation too). The weight w_c = 1/τ_c, with τ_c the integrated autocorrelation time
//!   of channel c's residuals at the MAP, counts each channel's samples as the independent
//!   ones they are worth (thinning by τ, without discarding data); otherwise the intervals
//!   come out too narrow. w_c = 1 until the MAP sets them.

use nalgebra::{DMatrix, DVector};

use super::data::ExperimentData;
use super::replay::{self, N_CHANNELS};
use super::{IdentifyError, Lanes};
use crate::hydraulics::{HydraulicParams, LANES};
use crate::parallel::{MapInto, ParallelMap};

/// The posterior of the identified parameters over some experiments.
#[derive(Debug)]
pub struct Posterior<'a> {
    keys: Vec<String>,
    ln_lo: Vec<f64>,
    ln_hi: Vec<f64>,
    base: HydraulicParams,
    data: &'a [ExperimentData],
    substeps: u32,
    weights: [f64; N_CHANNELS],
    samples: [f64; N_CHANNELS],
    runner: &'a dyn ParallelMap,
    gaussian: Option<GaussianPrior>,
    /// Per θ component, the keys tied to its key and their fixed ratio to it.
    tied: Vec<Vec<(String, f64)>>,
}

/// A Gaussian prior on θ on top of the box: `−½‖R(θ − m)‖²` with `RᵀR` the precision. Online
/// re-identification carries the last posterior forward through it.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianPrior {
    mean: Vec<f64>,
    root: DMatrix<f64>,
}

impl GaussianPrior {
    /// N(`mean`, `covariance`); `None` when the covariance is not symmetric positive
    /// definite or the sizes differ.
    pub fn new(mean: Vec<f64>, covariance: &DMatrix<f64>) -> Option<Self> {
        let d = mean.len();
        if covariance.nrows() != d || covariance.ncols() != d {
            return None;
        }
        let precision = covariance.clone().cholesky()?.inverse();
        // Precision = L Lᵀ, so R = Lᵀ gives RᵀR = precision.
        let root = precision.cholesky()?.l().transpose();
        root.iter()
            .all(|v| v.is_finite())
            .then_some(Self { mean, root })
    }

    /// The prior's residuals R(θ − m): `−½` their squared norm is the log prior.
    pub fn residuals(&self, theta: &[f64]) -> DVector<f64> {
        let diff = DVector::from_iterator(
            self.mean.len(),
            theta.iter().zip(&self.mean).map(|(t, m)| t - m),
        );
        &self.root * diff
    }

    /// The square root of the precision (the residuals' Jacobian).
    pub fn root(&self) -> &DMatrix<f64> {
        &self.root
    }
}

/// One scale for `leader` and `followers` tied to it at their ratios in `base`.
#[derive(Debug, Clone, PartialEq)]
pub struct TiedScale {
    /// Lowest ln(leader) at which every member lies in its `[ranges]` entry.
    pub ln_lo: f64,
    /// Highest such ln(leader).
    pub ln_hi: f64,
    /// Each follower and its ratio to the leader, in `followers`' order.
    pub ratios: Vec<(String, f64)>,
}

/// The scale of a tied group: every member must be a positive parameter of `base` inside its
/// `[ranges]` entry; a follower with value v and range [lo, hi] bounds ln(leader) to
/// [ln lo − ln r, ln hi − ln r], r = v / leader.
pub fn tied_scale(
    base: &HydraulicParams,
    leader: &str,
    followers: &[&str],
) -> Result<TiedScale, IdentifyError> {
    let member = |k: &str| -> Result<(f64, [f64; 2]), IdentifyError> {
        let v = base
            .get(k)
            .ok_or_else(|| IdentifyError::UnknownKey(k.to_owned()))?;
        let [lo, hi] = *base
            .ranges
            .0
            .get(k)
            .ok_or_else(|| IdentifyError::UnknownKey(k.to_owned()))?;
        if !(lo <= v && v <= hi) || v <= 0.0 {
            return Err(IdentifyError::OutsideRange {
                key: k.to_owned(),
                value: v,
                lo,
                hi,
            });
        }
        Ok((v, [lo, hi]))
    };
    let (lead, [lo, hi]) = member(leader)?;
    let mut out = TiedScale {
        ln_lo: lo.ln(),
        ln_hi: hi.ln(),
        ratios: Vec::with_capacity(followers.len()),
    };
    for f in followers {
        let (v, [flo, fhi]) = member(f)?;
        let ln_ratio = (v / lead).ln();
        out.ln_lo = out.ln_lo.max(flo.ln() - ln_ratio);
        out.ln_hi = out.ln_hi.min(fhi.ln() - ln_ratio);
        out.ratios.push(((*f).to_owned(), v / lead));
    }
    Ok(out)
}

impl<'a> Posterior<'a> {
    /// The posterior of `base.ranges`' keys over `data`, the model integrated with `substeps`
    /// RK4 steps per sample, batches evaluated on `runner`. The parameters not identified
    /// keep `base`'s values.
    pub fn new(
        base: &HydraulicParams,
        data: &'a [ExperimentData],
        substeps: u32,
        runner: &'a dyn ParallelMap,
    ) -> Result<Self, IdentifyError> {
        if data.is_empty() {
            return Err(IdentifyError::NoData);
        }
        let mut keys = Vec::new();
        let mut ln_lo = Vec::new();
        let mut ln_hi = Vec::new();
        for (k, [lo, hi]) in &base.ranges.0 {
            let v = base
                .get(k)
                .ok_or_else(|| IdentifyError::UnknownKey(k.clone()))?;
            if !(*lo <= v && v <= *hi) {
                return Err(IdentifyError::OutsideRange {
                    key: k.clone(),
                    value: v,
                    lo: *lo,
                    hi: *hi,
                });
            }
            keys.push(k.clone());
            ln_lo.push(lo.ln());
            ln_hi.push(hi.ln());
        }
        if keys.is_empty() {
            return Err(IdentifyError::NothingToIdentify);
        }
        let n = data.iter().map(ExperimentData::len).sum::<usize>() as f64;
        let n_keys = keys.len();
        Ok(Self {
            keys,
            ln_lo,
            ln_hi,
            base: base.clone(),
            data,
            substeps: substeps.max(1),
            weights: [1.0; N_CHANNELS],
            samples: [n; N_CHANNELS],
            runner,
            gaussian: None,
            tied: vec![Vec::new(); n_keys],
        })
    }

    /// The same posterior (keys, box, weights, priors, ties) over other experiments of the
    /// same lengths, such as the data with one input perturbed.
    pub fn over<'b>(&self, data: &'b [ExperimentData]) -> Posterior<'b>
    where
        'a: 'b,
    {
        let n = data.iter().map(ExperimentData::len).sum::<usize>() as f64;
        Posterior {
            keys: self.keys.clone(),
            ln_lo: self.ln_lo.clone(),
            ln_hi: self.ln_hi.clone(),
            base: self.base.clone(),
            data,
            substeps: self.substeps,
            weights: self.weights,
            samples: [n; N_CHANNELS],
            runner: self.runner,
            gaussian: self.gaussian.clone(),
            tied: self.tied.clone(),
        }
    }

    /// Number of identified parameters.
    pub fn dim(&self) -> usize {
        self.keys.len()
    }

    /// The identified keys, in θ's order.
    pub fn keys(&self) -> &[String] {
        &self.keys
    }

    /// The prior's box in θ (natural logarithms of the ranges).
    pub fn bounds(&self) -> (&[f64], &[f64]) {
        (&self.ln_lo, &self.ln_hi)
    }

    /// The experiments.
    pub fn data(&self) -> &[ExperimentData] {
        self.data
    }

    /// The runner its batches go to.
    pub fn runner(&self) -> &'a dyn ParallelMap {
        self.runner
    }

    /// RK4 steps per sample.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// The channel weights w_c = 1/τ_c.
    pub fn weights(&self) -> [f64; N_CHANNELS] {
        self.weights
    }

    /// Sets the channel weights (each in (0, 1]; others are clamped into it).
    pub fn set_weights(&mut self, w: [f64; N_CHANNELS]) {
        self.weights = w.map(|v| {
            if v.is_finite() {
                v.clamp(1e-3, 1.0)
            } else {
                1.0
            }
        });
    }

    /// Adds a Gaussian prior on θ (replacing any earlier one); `None` removes it.
    pub fn set_gaussian_prior(&mut self, prior: Option<GaussianPrior>) {
        self.gaussian = prior.filter(|p| p.mean.len() == self.keys.len());
    }

    /// The Gaussian prior on θ, if any.
    pub fn gaussian_prior(&self) -> Option<&GaussianPrior> {
        self.gaussian.as_ref()
    }

    /// The log of the Gaussian prior at θ (0 without one), up to a constant.
    pub fn log_gaussian_prior(&self, theta: &[f64]) -> f64 {
        self.gaussian
            .as_ref()
            .map_or(0.0, |g| -0.5 * g.residuals(theta).norm_squared())
    }

    /// Ties `followers` to `leader`: from now on they are no components of θ of their own but
    /// move with the leader at their base ratio to it (one scale for parameters one cause
    /// moves together, e.g. every leakage with the oil's viscosity). The leader's bounds
    /// shrink so that every follower stays within its own range ([`tied_scale`]).
    pub fn tie(&mut self, leader: &str, followers: &[&str]) -> Result<(), IdentifyError> {
        let scale = tied_scale(&self.base, leader, followers)?;
        let position = |keys: &[String], k: &str| {
            keys.iter()
                .position(|x| x == k)
                .ok_or_else(|| IdentifyError::UnknownKey(k.to_owned()))
        };
        position(&self.keys, leader)?;
        if followers.contains(&leader) {
            return Err(IdentifyError::UnknownKey(leader.to_owned()));
        }
        // A follower that led keys of its own hands them on, at their ratio to the leader.
        let mut carried = Vec::new();
        for (f, (_, ratio)) in followers.iter().zip(&scale.ratios) {
            let fi = position(&self.keys, f)?;
            self.keys.remove(fi);
            self.ln_lo.remove(fi);
            self.ln_hi.remove(fi);
            carried.extend(
                self.tied
                    .remove(fi)
                    .into_iter()
                    .map(|(k, r)| (k, r * ratio)),
            );
        }
        let li = position(&self.keys, leader)?;
        self.ln_lo[li] = self.ln_lo[li].max(scale.ln_lo);
        self.ln_hi[li] = self.ln_hi[li].min(scale.ln_hi);
        self.tied[li].extend(scale.ratios);
        self.tied[li].extend(carried);
        self.gaussian = None;
        Ok(())
    }

    /// The parameters at θ (the base with the identified keys replaced by e^θ, and the keys
    /// tied to them at their ratios).
    pub fn params(&self, theta: &[f64]) -> HydraulicParams {
        let mut p = self.base.clone();
        for ((k, t), tied) in self.keys.iter().zip(theta).zip(&self.tied) {
            let v0 = t.exp();
            if let Some(v) = p.get_mut(k) {
                *v = v0;
            }
            for (f, ratio) in tied {
                if let Some(v) = p.get_mut(f) {
                    *v = ratio * v0;
                }
            }
        }
        p
    }

    /// θ of `params` (the logarithms of its identified keys; NaN for a missing or
    /// non-positive one).
    pub fn theta_of(&self, params: &HydraulicParams) -> Vec<f64> {
        self.keys
            .iter()
            .map(|k| params.get(k).filter(|v| *v > 0.0).map_or(f64::NAN, f64::ln))
            .collect()
    }

    /// Whether θ lies in the prior's box.
    pub fn in_support(&self, theta: &[f64]) -> bool {
        theta.len() == self.keys.len()
            && theta
                .iter()
                .zip(self.ln_lo.iter().zip(&self.ln_hi))
                .all(|(t, (lo, hi))| t.is_finite() && lo <= t && t <= hi)
    }

    /// The sums of squared residuals of experiment `e` at θ, or `None` when the replay
    /// diverges.
    pub fn experiment_ss(&self, theta: &[f64], e: usize) -> Option<[f64; N_CHANNELS]> {
        let d = self.data.get(e)?;
        let model = replay::model_for(&self.params(theta), d, self.substeps);
        replay::sums_of_squares(&model, d)
    }

    /// The log likelihood (up to a constant) from the total sums of squares: the log
    /// posterior without its Gaussian prior.
    pub fn log_posterior_from_ss(&self, ss: &[f64; N_CHANNELS]) -> f64 {
        let mut lp = 0.0;
        for ((s, w), n) in ss.iter().zip(self.weights).zip(self.samples) {
            // A channel that fits exactly (noise-free data of the model itself) has no
            // finite likelihood; floor its sum of squares at the smallest positive number.
            lp -= 0.5 * w * n * s.max(f64::MIN_POSITIVE).ln();
        }
        lp
    }

    /// The log posterior at θ (up to a constant), on the calling thread; −∞ outside the
    /// prior's box or when the replay diverges.
    pub fn log_posterior(&self, theta: &[f64]) -> f64 {
        if !self.in_support(theta) {
            return f64::NEG_INFINITY;
        }
        match self.total_ss(theta) {
            Some(ss) => self.log_posterior_from_ss(&ss) + self.log_gaussian_prior(theta),
            None => f64::NEG_INFINITY,
        }
    }

    /// The sums of squared residuals per channel over every experiment at θ (experiments in
    /// order), or `None` when a replay diverges.
    pub fn total_ss(&self, theta: &[f64]) -> Option<[f64; N_CHANNELS]> {
        let mut total = [0.0; N_CHANNELS];
        for e in 0..self.data.len() {
            let ss = self.experiment_ss(theta, e)?;
            for (t, s) in total.iter_mut().zip(ss) {
                *t += s;
            }
        }
        Some(total)
    }

    /// The log posterior of every θ in `thetas` into `out`. The θ in the prior's box go in
    /// groups of [`LANES`], each group replayed over each experiment in one batched pass
    /// ([`replay::sums_of_squares_lanes`]), the (group, experiment) passes spread over the
    /// runner.
    pub fn log_posterior_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
        let e_n = self.data.len();
        let inside: Vec<usize> = (0..thetas.len())
            .filter(|&i| self.in_support(&thetas[i]))
            .collect();
        let groups: Vec<&[usize]> = inside.chunks(LANES).collect();
        let jobs: Vec<(usize, usize)> = (0..groups.len())
            .flat_map(|g| (0..e_n).map(move |e| (g, e)))
            .collect();
        let mut replayed: Vec<Lanes> = vec![Vec::new(); jobs.len()];
        self.runner.map_into(&mut replayed, &|j| {
            let (g, e) = jobs[j];
            let d = &self.data[e];
            let models: Vec<_> = groups[g]
                .iter()
                .map(|&i| replay::model_for(&self.params(&thetas[i]), d, self.substeps))
                .collect();
            replay::sums_of_squares_lanes(&models, d)
        });
        let mut totals: Vec<Option<[f64; N_CHANNELS]>> = vec![None; thetas.len()];
        let mut failed = vec![false; thetas.len()];
        for (&(g, _), lanes) in jobs.iter().zip(&replayed) {
            for (&i, r) in groups[g].iter().zip(lanes) {
                match r {
                    Some(ss) => {
                        let t = totals[i].get_or_insert([0.0; N_CHANNELS]);
                        for (a, s) in t.iter_mut().zip(ss) {
                            *a += s;
                        }
                    }
                    None => failed[i] = true,
                }
            }
        }
        for (((o, t), f), theta) in out.iter_mut().zip(&totals).zip(&failed).zip(thetas) {
            *o = match t {
                Some(ss) if !f => self.log_posterior_from_ss(ss) + self.log_gaussian_prior(theta),
                _ => f64::NEG_INFINITY,
            };
        }
    }

    /// The residual standard deviation per channel at θ (√(SS/n)), NaN when it diverges.
    pub fn sigma(&self, theta: &[f64]) -> [f64; N_CHANNELS] {
        let Some(total) = self.total_ss(theta) else {
            return [f64::NAN; N_CHANNELS];
        };
        let mut out = [0.0; N_CHANNELS];
        for ((o, t), n) in out.iter_mut().zip(total).zip(self.samples) {
            *o = (t / n).sqrt();
        }
        out
    }
}

impl super::mcmc::LogDensity for Posterior<'_> {
    fn dim(&self) -> usize {
        self.keys.len()
    }

    fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
        self.log_posterior_batch(thetas, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
    use crate::parallel::Serial;
    use crate::plant::RigConfig;
    use crate::runtime::pool::ThreadedRunner;

    /// The batched log posterior (groups of lanes, spread over threads) equals the scalar one
    /// θ by θ, bit for bit, with θ outside the box and a batch that is not a multiple of the
    /// lanes.
    #[test]
    fn the_batch_equals_the_scalar_posterior() {
        let nominal: HydraulicParams = teleop_common::config::parse_toml(
            &std::fs::read_to_string(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../deploy/config/plant.toml"
            ))
            .unwrap(),
            "plant",
        )
        .unwrap();
        let settings = ExperimentSettings {
            duration_s: 1.0,
            ..ExperimentSettings::default()
        };
        let data: Vec<ExperimentData> = EXPERIMENTS[..2]
            .iter()
            .map(|spec| {
                let mut rig =
                    experiment::emulated_rig(spec, &settings, &nominal, &RigConfig::default(), 5);
                experiment::run(spec, &settings, &mut rig, nominal.supply.pt_pa, 5).unwrap()
            })
            .collect();
        let threaded = ThreadedRunner::new(2);
        for runner in [&Serial as &dyn ParallelMap, &threaded] {
            let post = Posterior::new(&nominal, &data, 2, runner).unwrap();
            let t0 = post.theta_of(&nominal);
            let mut thetas: Vec<Vec<f64>> = (0..7)
                .map(|j| {
                    t0.iter()
                        .enumerate()
                        .map(|(k, t)| t + 0.02 * ((j * 7 + k) % 5) as f64 - 0.04)
                        .collect()
                })
                .collect();
            // Outside the prior's box.
            thetas[2][0] = post.bounds().1[0] + 1.0;
            let mut batch = vec![f64::NEG_INFINITY; thetas.len()];
            post.log_posterior_batch(&thetas, &mut batch);
            let scalar: Vec<f64> = thetas.iter().map(|t| post.log_posterior(t)).collect();
            assert_eq!(batch[2], f64::NEG_INFINITY);
            assert!(batch.iter().filter(|v| v.is_finite()).count() == 6);
            for (b, s) in batch.iter().zip(&scalar) {
                assert_eq!(b.to_bits(), s.to_bits(), "{batch:?} {scalar:?}");
            }
        }
    }

    /// Tied keys leave θ, move with their leader at their base ratio, and narrow its bounds
    /// so that each stays in its own range; a Gaussian prior adds −½‖R(θ − m)‖².
    #[test]
    fn tied_keys_follow_their_leader_and_a_gaussian_prior_adds_its_term() {
        let mut base = HydraulicParams::default();
        base.ranges.0.retain(|k, _| k.starts_with("leakage"));
        let data = vec![ExperimentData {
            name: "w".into(),
            dt_s: 1e-3,
            t_s: vec![0.0, 1e-3],
            u_v: vec![0.0; 2],
            ps_pa: vec![14e6; 2],
            pt_pa: vec![3e5; 2],
            load_kg: vec![0.0; 2],
            x_m: vec![0.5; 2],
            p1_pa: vec![2e6; 2],
            p2_pa: vec![3.6e6; 2],
            us_v: vec![0.0; 2],
            force_n: vec![0.0; 2],
            ..Default::default()
        }];
        let mut post = Posterior::new(&base, &data, 1, &Serial).unwrap();
        assert_eq!(post.dim(), 3);
        post.tie(
            "leakage.li_m3_per_s_pa",
            &["leakage.l1_m3_per_s_pa", "leakage.l2_m3_per_s_pa"],
        )
        .unwrap();
        assert_eq!(post.keys(), ["leakage.li_m3_per_s_pa"]);
        let t0 = post.theta_of(&base);
        let p = post.params(&[t0[0] + 3f64.ln()]);
        for k in [
            "leakage.li_m3_per_s_pa",
            "leakage.l1_m3_per_s_pa",
            "leakage.l2_m3_per_s_pa",
        ] {
            let r = p.get(k).unwrap() / base.get(k).unwrap();
            assert!((r - 3.0).abs() < 1e-12, "{k}: {r}");
        }
        // Every range is ×0.25 to ×4 of the nominal value: the scale's bounds are the same.
        let (lo, hi) = post.bounds();
        assert!((hi[0] - lo[0] - 16f64.ln()).abs() < 1e-9, "{lo:?} {hi:?}");
        assert!(post.tie("leakage.l1_m3_per_s_pa", &[]).is_err());

        let without = post.log_posterior(&[t0[0] + 0.1]);
        let cov = nalgebra::DMatrix::from_element(1, 1, 0.04);
        post.set_gaussian_prior(GaussianPrior::new(t0.clone(), &cov));
        let with = post.log_posterior(&[t0[0] + 0.1]);
        // −½ (0.1 / 0.2)² = −0.125.
        assert!((with - without + 0.125).abs() < 1e-9, "{with} {without}");
    }
}
