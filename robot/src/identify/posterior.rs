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

use super::data::ExperimentData;
use super::replay::{self, N_CHANNELS};
use super::{IdentifyError, Lanes, ParallelMap};
use crate::hydraulics::{HydraulicParams, LANES};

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
        })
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

    /// The parameters at θ (the base with the identified keys replaced by e^θ).
    pub fn params(&self, theta: &[f64]) -> HydraulicParams {
        let mut p = self.base.clone();
        for (k, t) in self.keys.iter().zip(theta) {
            if let Some(v) = p.get_mut(k) {
                *v = t.exp();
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

    /// The log posterior (up to a constant) from the total sums of squares.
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
        let mut total = [0.0; N_CHANNELS];
        for e in 0..self.data.len() {
            match self.experiment_ss(theta, e) {
                Some(ss) => {
                    for (t, s) in total.iter_mut().zip(ss) {
                        *t += s;
                    }
                }
                None => return f64::NEG_INFINITY,
            }
        }
        self.log_posterior_from_ss(&total)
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
        self.runner.map_lanes(&mut replayed, &|j| {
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
        for ((o, t), f) in out.iter_mut().zip(&totals).zip(&failed) {
            *o = match t {
                Some(ss) if !f => self.log_posterior_from_ss(ss),
                _ => f64::NEG_INFINITY,
            };
        }
    }

    /// The residual standard deviation per channel at θ (√(SS/n)), NaN when it diverges.
    pub fn sigma(&self, theta: &[f64]) -> [f64; N_CHANNELS] {
        let mut total = [0.0; N_CHANNELS];
        for e in 0..self.data.len() {
            match self.experiment_ss(theta, e) {
                Some(ss) => {
                    for (t, s) in total.iter_mut().zip(ss) {
                        *t += s;
                    }
                }
                None => return [f64::NAN; N_CHANNELS],
            }
        }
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
    use crate::identify::Serial;
    use crate::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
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
}
