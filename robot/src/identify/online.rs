//! Online re-identification (beyond the paper, which keeps the oil's properties constant): the
//! posterior carried from window to window with a forgetting factor, and the rule that decides
//! when the shadow's parameters change.
//!
//! Each update takes the last window of the station's own measurements (valve command, supply,
//! position, chamber pressures, spool) and computes the posterior
//!
//! `p_t(θ) ∝ L_window(θ) · N(θ; m_{t−1} + ṁ·Δt, Σ_{t−1}/λ)` within the prior's box:
//!
//! - The prior is the previous posterior's Laplace approximation, its mean carried forward at
//!   the rate the last two updates moved it (a drift goes on between windows), its covariance
//!   widened by 1/λ (λ in (0, 1]: exponential forgetting, an old window weighs λ^age).
//! - The window is cut into segments, each replayed from the station's state estimate at its
//!   start (multiple shooting): a replay of normal operation started standing still would be
//!   millimetres off within a second, and that error, not the drift, would pull the fit.
//! - θ holds one scale per group of parameters one cause moves ([`DRIFTING`]: every leakage
//!   with the oil's viscosity, and the viscous friction); the other parameters keep the
//!   shadow's values.
//! - The mode comes from Levenberg–Marquardt warm-started at the prior's mean, the covariance
//!   from the Laplace approximation there ([`super::fit`]).
//!
//! The shadow's parameters change only when both hold ([`OnlineIdentifier::update`]):
//! - the posterior has moved: the shadow's value of some parameter lies outside the new
//!   posterior's 95 % interval (the Laplace interval, widened to the scatter of the updates
//!   about their prediction where that is larger, since a window's likelihood ignores the
//!   model's own error), and differs from the new mode by more than
//!   [`OnlineConfig::min_change`];
//! - the new mode predicts the window better: its log likelihood on the window exceeds that of
//!   the shadow's parameters.
//!
//! A swap sets the shadow to the new mode carried [`OnlineConfig::lead_s`] ahead at the
//! posterior's rate of change, so that under a drift the shadow predicts the next window with
//! the plant of that window rather than of the last.
//!
//! Pure like the rest of `identify`: no threads of its own, no clock (the caller passes the
//! window's time).

use nalgebra::DMatrix;
use teleop_common::config::{self, Invalid, Validate};

use super::IdentifyError;
use super::data::ExperimentData;
use super::fit::{self, FitSettings};
use super::posterior::{GaussianPrior, Posterior, tied_scale};
use super::run::residual_taus;
use crate::hydraulics::HydraulicParams;
use crate::parallel::ParallelMap;

/// Settings of online re-identification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineConfig {
    /// Length of the window each update takes \[s\].
    pub window_s: f64,
    /// The window is cut into segments of this length, each replayed from the station's
    /// state estimate at its start (multiple shooting: the open-loop drift of a replay cannot
    /// build up over the whole window) \[s\].
    pub segment_s: f64,
    /// Forgetting factor λ in (0, 1]: the previous posterior's covariance is divided by it.
    pub forgetting: f64,
    /// RK4 steps per sample of the window's replay.
    pub substeps: u32,
    /// The fit of each update.
    pub fit: FitSettings,
    /// Half-width of the intervals of the swap rule, in posterior standard deviations.
    pub interval_z: f64,
    /// The smallest relative change of a parameter the swap rule acts on: a window of a few
    /// thousand samples gives intervals narrower than the model's own error (0.1 % on the
    /// leakage scale), so a change below this counts as no move.
    pub min_change: f64,
    /// How far ahead of the last window's mode the shadow's parameters are set when it
    /// swaps, at the posterior's rate of change \[s\]. Under a drift the mode lags the plant
    /// the shadow is about to predict: the mode describes the window just gone, the shadow
    /// the next one. The mode's own prior is already carried forward at the rate, so it lags
    /// by less than the window; the default, 0.75 s for 2 s windows, did best on linear and
    /// exponential drifts alike (docs/MEASUREMENTS.md has the leads tried).
    pub lead_s: f64,
    /// The groups re-identified: each moves by one scale, its first key the one θ holds and
    /// the others at their ratios to it (every key must be in the plant file's `[ranges]`).
    /// The keys in no group keep the shadow's values.
    pub groups: &'static [&'static [&'static str]],
}

/// What warm oil changes, as the scales one cause moves: every leakage coefficient with the
/// oil's viscosity (laminar leakage flow goes as 1/μ), and the viscous friction. Separately,
/// the three leakages lie on a ridge a window of normal operation cannot resolve (internal and
/// external leakage of chamber 1 trade off); as one scale they are pinned down in seconds. The
/// rest of the plant (geometry, valve, bulk modulus, mass) stays as identified offline.
pub const DRIFTING: [&[&str]; 2] = [
    &[
        "leakage.li_m3_per_s_pa",
        "leakage.l1_m3_per_s_pa",
        "leakage.l2_m3_per_s_pa",
    ],
    &["friction.kv_n_s_per_m"],
];

impl Default for OnlineConfig {
    fn default() -> Self {
        Self {
            window_s: 2.0,
            segment_s: 1.0,
            forgetting: 0.05,
            substeps: 2,
            fit: FitSettings {
                max_iterations: 40,
                ..FitSettings::default()
            },
            interval_z: 1.96,
            min_change: 0.01,
            lead_s: 0.75,
            groups: &DRIFTING,
        }
    }
}

impl Validate for OnlineConfig {
    fn validate(&self) -> Result<(), Invalid> {
        config::positive("window_s", self.window_s)?;
        config::positive("segment_s", self.segment_s)?;
        if self.segment_s > self.window_s {
            return Err(Invalid::new(
                "segment_s",
                format!(
                    "must be at most window_s ({}), got {}",
                    self.window_s, self.segment_s
                ),
            ));
        }
        if !(self.forgetting > 0.0 && self.forgetting <= 1.0) {
            return Err(Invalid::new(
                "forgetting",
                format!("must be in (0, 1], got {}", self.forgetting),
            ));
        }
        if self.substeps == 0 {
            return Err(Invalid::new("substeps", "must be at least 1"));
        }
        self.fit.validate_in("fit")?;
        config::positive("interval_z", self.interval_z)?;
        if !(0.0..1.0).contains(&self.min_change) {
            return Err(Invalid::new(
                "min_change",
                format!("must be in [0, 1), got {}", self.min_change),
            ));
        }
        config::non_negative("lead_s", self.lead_s)
    }
}

/// Weight of the newest update in the innovations' running mean square.
const INNOVATION_WEIGHT: f64 = 0.3;

/// A Gaussian belief about θ (natural logarithms of the identified parameters).
#[derive(Debug, Clone, PartialEq)]
pub struct Belief {
    /// Mode (the Laplace mean).
    pub theta: Vec<f64>,
    /// Covariance.
    pub covariance: DMatrix<f64>,
}

impl Belief {
    /// Standard deviation of θ_j.
    pub fn sd(&self, j: usize) -> f64 {
        self.covariance[(j, j)].max(0.0).sqrt()
    }
}

/// One parameter of an update's posterior, in the parameter's own unit.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ParamSummary {
    /// Dotted plant-file key.
    pub key: String,
    /// Mode.
    pub value: f64,
    /// Lower end of the 95 % interval.
    pub q025: f64,
    /// Upper end of the 95 % interval.
    pub q975: f64,
}

/// What one update found and decided.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OnlineUpdate {
    /// Updates so far, this one included.
    pub update: u64,
    /// Whether the shadow's parameters changed.
    pub swapped: bool,
    /// Keys whose shadow value lies outside the new posterior's 95 % interval.
    pub moved: Vec<String>,
    /// Log likelihood of the window under the shadow's parameters (before any swap).
    pub loglik_shadow: f64,
    /// Log likelihood of the window under the new mode.
    pub loglik_new: f64,
    /// The new posterior, every identified parameter.
    pub posterior: Vec<ParamSummary>,
    /// Levenberg–Marquardt iterations of the update.
    pub fit_iterations: usize,
}

/// Why an update could not be made.
#[derive(Debug, thiserror::Error)]
pub enum OnlineError {
    /// The window or the plant file was refused.
    #[error(transparent)]
    Identify(#[from] IdentifyError),
    /// The model diverged on the window from the current mode.
    #[error("the model diverges on the window from the current parameters")]
    Diverged,
    /// The settings are out of range; names the key.
    #[error("online re-identification: {0}")]
    Config(#[from] Invalid),
}

/// The running posterior and the parameters the shadow runs.
#[derive(Debug, Clone)]
pub struct OnlineIdentifier {
    config: OnlineConfig,
    base: HydraulicParams,
    keys: Vec<String>,
    /// Per θ component, the keys tied to its key and their ratio to it.
    tied: Vec<Vec<(String, f64)>>,
    belief: Belief,
    /// The mode the shadow runs (of the last swap).
    shadow_theta: Vec<f64>,
    updates: u64,
    swaps: u64,
    /// Each θ component's rate of change [1/s], from the last two updates.
    rate: Vec<f64>,
    /// Each θ component's mean squared innovation (new mode less the prior's mean),
    /// exponentially weighted: how far updates scatter about their prediction.
    innovation_var: Vec<f64>,
    /// Time of the last update \[s\].
    last_t_s: Option<f64>,
}

impl OnlineIdentifier {
    /// Starts from `start` (the shadow's parameters now; its `[ranges]` name the identified
    /// keys and bound them) with `covariance` as the starting belief's, or, when `None`, a
    /// broad one: each θ_j with the standard deviation of a quarter of its range.
    pub fn new(
        config: OnlineConfig,
        start: &HydraulicParams,
        covariance: Option<DMatrix<f64>>,
    ) -> Result<Self, OnlineError> {
        config.validate()?;
        let mut base = start.clone();
        let all: Vec<&str> = config
            .groups
            .iter()
            .flat_map(|g| g.iter().copied())
            .collect();
        if let Some(k) = all.iter().find(|k| !start.ranges.0.contains_key(**k)) {
            return Err(IdentifyError::UnknownKey((*k).to_owned()).into());
        }
        base.ranges.0.retain(|k, _| all.contains(&k.as_str()));
        // θ's order is the posterior's: the leaders in the ranges' (sorted) order.
        let mut keys = Vec::new();
        let mut tied = Vec::new();
        let mut theta = Vec::new();
        let mut broad = Vec::new();
        for k in base.ranges.0.keys() {
            let Some((leader, followers)) = config
                .groups
                .iter()
                .filter_map(|g| g.split_first())
                .find(|(l, _)| **l == k.as_str())
            else {
                continue;
            };
            let scale = tied_scale(&base, leader, followers)?;
            let lead = base
                .get(leader)
                .ok_or_else(|| IdentifyError::UnknownKey((*leader).to_owned()))?;
            keys.push(k.clone());
            tied.push(scale.ratios);
            theta.push(lead.ln());
            let w = (scale.ln_hi - scale.ln_lo) / 4.0;
            broad.push(w * w);
        }
        if keys.is_empty() {
            return Err(IdentifyError::NothingToIdentify.into());
        }
        let d = keys.len();
        let covariance = covariance
            .filter(|c| c.nrows() == d && c.ncols() == d)
            .unwrap_or_else(|| DMatrix::from_diagonal(&nalgebra::DVector::from_vec(broad)));
        let belief = Belief { theta, covariance };
        Ok(Self {
            config,
            base,
            keys,
            tied,
            shadow_theta: belief.theta.clone(),
            belief,
            updates: 0,
            rate: vec![0.0; d],
            innovation_var: vec![0.0; d],
            last_t_s: None,
            swaps: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &OnlineConfig {
        &self.config
    }

    /// The identified keys, in θ's order.
    pub fn keys(&self) -> &[String] {
        &self.keys
    }

    /// The running posterior.
    pub fn belief(&self) -> &Belief {
        &self.belief
    }

    /// Updates made and swaps among them.
    pub fn counts(&self) -> (u64, u64) {
        (self.updates, self.swaps)
    }

    /// The parameters the shadow runs: the start with the identified keys at the posterior's
    /// mode of the last swap.
    pub fn shadow_params(&self) -> HydraulicParams {
        self.params_at(&self.shadow_theta)
    }

    fn params_at(&self, theta: &[f64]) -> HydraulicParams {
        let mut p = self.base.clone();
        for ((k, t), tied) in self.keys.iter().zip(theta).zip(&self.tied) {
            if let Some(v) = p.get_mut(k) {
                *v = t.exp();
            }
            for (f, ratio) in tied {
                if let Some(v) = p.get_mut(f) {
                    *v = ratio * t.exp();
                }
            }
        }
        p
    }

    /// The window's posterior over the identifier's θ, the groups tied. The start's values
    /// lie inside the ranges (checked in `new`); the posterior's θ are given explicitly, so
    /// its base only supplies the parameters not identified.
    fn window_posterior<'a>(
        &self,
        window: &'a [ExperimentData],
        runner: &'a dyn ParallelMap,
    ) -> Result<Posterior<'a>, OnlineError> {
        let mut post = Posterior::new(&self.base, window, self.config.substeps, runner)?;
        for g in self.config.groups {
            if let [leader, followers @ ..] = g
                && !followers.is_empty()
            {
                post.tie(leader, followers)?;
            }
        }
        // The identifier's θ is the posterior's (both order the groups' leaders as the ranges).
        if post.keys() != self.keys.as_slice() {
            return Err(IdentifyError::UnknownKey(post.keys().join(",")).into());
        }
        Ok(post)
    }

    /// The keys whose new mode lies outside the interval about the shadow's value and moved
    /// by at least `min_change`.
    fn moved_keys(&self, fit: &fit::Fit) -> Vec<String> {
        let z = self.config.interval_z;
        self.keys
            .iter()
            .enumerate()
            .filter(|&(j, _)| {
                // The Laplace interval, or the updates' own scatter when that is wider (the
                // window's likelihood ignores the model's own error).
                let sd = fit.covariance[(j, j)]
                    .max(self.innovation_var[j])
                    .max(0.0)
                    .sqrt();
                let step = (fit.theta[j] - self.shadow_theta[j]).abs();
                step > z * sd && step > self.config.min_change.ln_1p()
            })
            .map(|(_, k)| k.clone())
            .collect()
    }

    /// Every key's value and interval under the belief `new`, the tied keys at their ratios.
    fn summary_of(&self, new: &Belief) -> Vec<ParamSummary> {
        let z = self.config.interval_z;
        self.keys
            .iter()
            .enumerate()
            .flat_map(|(j, k)| {
                let (t, sd) = (new.theta[j], new.sd(j));
                std::iter::once((k.clone(), 1.0))
                    .chain(self.tied[j].iter().cloned())
                    .map(move |(key, ratio)| ParamSummary {
                        key,
                        value: ratio * t.exp(),
                        q025: ratio * (t - z * sd).exp(),
                        q975: ratio * (t + z * sd).exp(),
                    })
            })
            .collect()
    }

    /// One update from `window` (the segments of the station's last measurements, ending at
    /// `t_s`), replays on `runner`. The running posterior always moves to the window's; the shadow's
    /// parameters change only under the rule in the module's documentation.
    pub fn update(
        &mut self,
        window: &[ExperimentData],
        t_s: f64,
        runner: &dyn ParallelMap,
    ) -> Result<OnlineUpdate, OnlineError> {
        let mut post = self.window_posterior(window, runner)?;
        // The prior's mean: the last mode carried forward at its rate of change (a drift
        // continues between windows), kept in the box.
        let dt_s = self.last_t_s.map_or(0.0, |t| (t_s - t).max(0.0));
        let (lo, hi) = post.bounds();
        let (lo, hi) = (lo.to_vec(), hi.to_vec());
        let theta0: Vec<f64> = self
            .belief
            .theta
            .iter()
            .zip(&self.rate)
            .zip(lo.iter().zip(&hi))
            .map(|((t, r), (lo, hi))| (t + r * dt_s).clamp(*lo, *hi))
            .collect();
        // Channel weights from the residuals' autocorrelation at the current mode, as offline.
        let tau = residual_taus(&post, &theta0);
        post.set_weights(tau.map(|t| 1.0 / t));
        let widened = &self.belief.covariance / self.config.forgetting;
        post.set_gaussian_prior(GaussianPrior::new(theta0.clone(), &widened));
        let fit = fit::fit_map(&post, &theta0, &self.config.fit).ok_or(OnlineError::Diverged)?;
        self.updates += 1;

        let moved = self.moved_keys(&fit);
        let loglik = |theta: &[f64]| -> f64 {
            post.total_ss(theta)
                .map_or(f64::NEG_INFINITY, |ss| post.log_posterior_from_ss(&ss))
        };
        let loglik_shadow = loglik(&self.shadow_theta);
        let loglik_new = loglik(&fit.theta);
        let new = Belief {
            theta: fit.theta,
            covariance: fit.covariance,
        };
        let swapped = !moved.is_empty() && loglik_new > loglik_shadow;
        let posterior = self.summary_of(&new);
        if dt_s > 0.0 {
            for ((r, new_t), old_t) in self.rate.iter_mut().zip(&new.theta).zip(&self.belief.theta)
            {
                *r = (new_t - old_t) / dt_s;
            }
        }
        if swapped {
            // The mode carried `lead_s` ahead at the rate just measured, kept in the box.
            self.shadow_theta = new
                .theta
                .iter()
                .zip(&self.rate)
                .zip(lo.iter().zip(&hi))
                .map(|((t, r), (lo, hi))| (t + r * self.config.lead_s).clamp(*lo, *hi))
                .collect();
            self.swaps += 1;
        }
        for ((v, new_t), pred) in self.innovation_var.iter_mut().zip(&new.theta).zip(&theta0) {
            let e = new_t - pred;
            // The first two updates have no prediction worth the name (the rate starts from
            // the first, which moves off the start): they start the rate, not the scatter.
            *v = match self.updates {
                1 | 2 => 0.0,
                3 => e * e,
                _ => (1.0 - INNOVATION_WEIGHT) * *v + INNOVATION_WEIGHT * e * e,
            };
        }
        self.last_t_s = Some(t_s);
        self.belief = new;
        Ok(OnlineUpdate {
            update: self.updates,
            swapped,
            moved,
            loglik_shadow,
            loglik_new,
            posterior,
            fit_iterations: fit.iterations,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_pass_and_a_bad_value_is_named_by_its_key() {
        assert_eq!(OnlineConfig::default().validate(), Ok(()));
        let key = |c: OnlineConfig| c.validate().map_err(|e| e.key);
        let d = OnlineConfig::default;
        assert_eq!(
            key(OnlineConfig {
                window_s: 0.0,
                ..d()
            }),
            Err("window_s".into())
        );
        assert_eq!(
            key(OnlineConfig {
                segment_s: 3.0,
                ..d()
            }),
            Err("segment_s".into())
        );
        assert_eq!(
            key(OnlineConfig {
                forgetting: 1.5,
                ..d()
            }),
            Err("forgetting".into())
        );
        assert_eq!(
            key(OnlineConfig { substeps: 0, ..d() }),
            Err("substeps".into())
        );
        assert_eq!(
            key(OnlineConfig {
                interval_z: -1.0,
                ..d()
            }),
            Err("interval_z".into())
        );
        assert_eq!(
            key(OnlineConfig {
                min_change: 1.0,
                ..d()
            }),
            Err("min_change".into())
        );
        assert_eq!(
            key(OnlineConfig {
                lead_s: f64::NAN,
                ..d()
            }),
            Err("lead_s".into())
        );
        let fit = FitSettings {
            fd_step: 0.0,
            ..FitSettings::default()
        };
        assert_eq!(key(OnlineConfig { fit, ..d() }), Err("fit.fd_step".into()));
    }

    #[test]
    fn settings_out_of_range_are_refused() {
        let p = HydraulicParams::default();
        for cfg in [
            OnlineConfig {
                forgetting: 0.0,
                ..OnlineConfig::default()
            },
            OnlineConfig {
                forgetting: 1.5,
                ..OnlineConfig::default()
            },
            OnlineConfig {
                segment_s: 3.0,
                ..OnlineConfig::default()
            },
            OnlineConfig {
                min_change: 1.0,
                ..OnlineConfig::default()
            },
            OnlineConfig {
                lead_s: -1.0,
                ..OnlineConfig::default()
            },
            OnlineConfig {
                window_s: f64::NAN,
                ..OnlineConfig::default()
            },
        ] {
            assert!(matches!(
                OnlineIdentifier::new(cfg, &p, None),
                Err(OnlineError::Config(_))
            ));
        }
        let unknown = OnlineConfig {
            groups: &[&["valve.no_such_key"]],
            ..OnlineConfig::default()
        };
        assert!(matches!(
            OnlineIdentifier::new(unknown, &p, None),
            Err(OnlineError::Identify(IdentifyError::UnknownKey(_)))
        ));
    }

    /// θ holds one scale per group; the followers keep their ratio to the leader, and the
    /// leader's bounds shrink to keep every follower in its range.
    #[test]
    fn groups_move_as_one_scale() {
        let p = HydraulicParams::default();
        let id = OnlineIdentifier::new(OnlineConfig::default(), &p, None).unwrap();
        assert_eq!(
            id.keys(),
            ["friction.kv_n_s_per_m", "leakage.li_m3_per_s_pa"]
        );
        let mut theta = id.belief().theta.clone();
        theta[1] += 2f64.ln();
        let q = id.params_at(&theta);
        for k in [
            "leakage.li_m3_per_s_pa",
            "leakage.l1_m3_per_s_pa",
            "leakage.l2_m3_per_s_pa",
        ] {
            let ratio = q.get(k).unwrap() / p.get(k).unwrap();
            assert!((ratio - 2.0).abs() < 1e-12, "{k}: {ratio}");
        }
        // e^(ln v) is v to rounding.
        let close = |a: f64, b: f64| (a / b - 1.0).abs() < 1e-12;
        assert!(close(q.friction.kv_n_s_per_m, p.friction.kv_n_s_per_m));
        let s = id.shadow_params();
        assert!(close(s.leakage.l2_m3_per_s_pa, p.leakage.l2_m3_per_s_pa));
        assert_eq!(s.cylinder, p.cylinder);
    }
}
