//! Force rendering (paper 5.4): the robot's force-sensor reading scaled 35:1, along the
//! mapped axis opposing penetration, clamped to the device's limit, rate-limited, and faded to
//! zero when the robot's state goes stale or the link is lost; never a step on reconnect.
//! Pure: time and inputs are arguments.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, positive};

/// Force rendering settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ForceConfig {
    /// Robot force ÷ this = force in the hand (the paper's 35:1).
    pub scale_down: f64,
    /// Hard limit of the rendered force (the paper caps at 7 N) \[N\].
    pub limit_n: f64,
    /// Continuous force the device can sustain (PHANTOM Premium 1.5: 6.2 N): above it the
    /// station warns \[N\].
    pub continuous_n: f64,
    /// Largest change of the rendered force per second [N/s].
    pub rate_n_per_s: f64,
    /// Robot state older than this is stale: the force fades out \[ms\].
    pub stale_ms: f64,
}

impl Default for ForceConfig {
    fn default() -> Self {
        Self {
            scale_down: teleop_common::force::HAND_SCALE_DOWN,
            limit_n: teleop_common::force::HAND_LIMIT_N,
            continuous_n: 6.2,
            rate_n_per_s: 200.0,
            stale_ms: 50.0,
        }
    }
}

impl Validate for ForceConfig {
    fn validate(&self) -> Result<(), Invalid> {
        positive("scale_down", self.scale_down)?;
        positive("limit_n", self.limit_n)?;
        positive("continuous_n", self.continuous_n)?;
        positive("rate_n_per_s", self.rate_n_per_s)?;
        positive("stale_ms", self.stale_ms)
    }
}

/// Why the rendered force is what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ForceStatus {
    /// Following the robot's force.
    Rendering,
    /// Clamped at the limit.
    Clamped,
    /// Fading out: robot state stale or link lost.
    Faded,
}

/// The rendered force and its status.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceOutput {
    /// Force in the hand along the mapped axis \[N\] (negative pushes the hand back when the
    /// robot is squeezing, i.e. opposing the direction that increases penetration).
    pub force_n: f64,
    /// Status.
    pub status: ForceStatus,
    /// Above the device's continuous rating.
    pub over_continuous: bool,
}

/// The force renderer's state: the last rendered force.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceRenderer {
    cfg: ForceConfig,
    last_n: f64,
}

impl ForceRenderer {
    /// A renderer at zero force.
    pub fn new(cfg: ForceConfig) -> Self {
        Self { cfg, last_n: 0.0 }
    }

    /// One tick of `dt_s`: `robot_force_n` is the sensed contact force (positive in
    /// compression), `state_age_s` the age of the newest robot state, `link_ok` whether the
    /// link is not Lost.
    pub fn step(
        &mut self,
        dt_s: f64,
        robot_force_n: f64,
        state_age_s: f64,
        link_ok: bool,
    ) -> ForceOutput {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s.min(0.1)
        } else {
            0.0
        };
        let fresh = link_ok && state_age_s.is_finite() && state_age_s * 1e3 <= self.cfg.stale_ms;
        let (target, status) = if fresh && robot_force_n.is_finite() {
            // The contact pushes back against extension: render it as a force towards −x.
            let f = -robot_force_n / self.cfg.scale_down;
            if f.abs() > self.cfg.limit_n {
                (
                    f.clamp(-self.cfg.limit_n, self.cfg.limit_n),
                    ForceStatus::Clamped,
                )
            } else {
                (f, ForceStatus::Rendering)
            }
        } else {
            (0.0, ForceStatus::Faded)
        };
        let max_step = self.cfg.rate_n_per_s * dt;
        let next = self.last_n + (target - self.last_n).clamp(-max_step, max_step);
        self.last_n = next.clamp(-self.cfg.limit_n, self.cfg.limit_n);
        ForceOutput {
            force_n: self.last_n,
            status,
            over_continuous: self.last_n.abs() > self.cfg.continuous_n,
        }
    }

    /// The last rendered force \[N\].
    pub fn last_n(&self) -> f64 {
        self.last_n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn scales_35_to_1_and_clamps() {
        let mut r = ForceRenderer::new(ForceConfig::default());
        let mut o = r.step(1e-3, 0.0, 0.0, true);
        for _ in 0..100 {
            o = r.step(1e-3, 140.0, 0.0, true);
        }
        assert!((o.force_n + 4.0).abs() < 1e-9 && o.status == ForceStatus::Rendering);
        for _ in 0..100 {
            o = r.step(1e-3, 1000.0, 0.0, true);
        }
        assert!(
            (o.force_n + 7.0).abs() < 1e-9 && o.status == ForceStatus::Clamped && o.over_continuous
        );
    }

    #[test]
    fn fades_on_stale_state_and_lost_link_without_steps() {
        let mut r = ForceRenderer::new(ForceConfig::default());
        for _ in 0..100 {
            r.step(1e-3, 175.0, 0.0, true);
        }
        assert!((r.last_n() + 5.0).abs() < 1e-9);
        let mut prev = r.last_n();
        for k in 0..100 {
            let o = r.step(1e-3, 175.0, 0.051 + k as f64 * 1e-3, true);
            assert!((o.force_n - prev).abs() <= 0.2 + 1e-12, "rate-limited fade");
            prev = o.force_n;
        }
        assert_eq!(r.last_n(), 0.0);
        // Reconnect: the force comes back at the rate limit, not as a step.
        let o = r.step(1e-3, 175.0, 0.0, true);
        assert!((o.force_n + 0.2).abs() < 1e-12);
        for _ in 0..100 {
            r.step(1e-3, 175.0, 0.0, false);
        }
        assert_eq!(r.last_n(), 0.0, "lost link");
    }

    proptest! {
        #[test]
        fn always_bounded_and_rate_limited(forces in proptest::collection::vec(-1e5f64..1e5, 1..300), ages in proptest::collection::vec(0.0f64..0.2, 1..300)) {
            let cfg = ForceConfig::default();
            let mut r = ForceRenderer::new(cfg);
            let mut prev = 0.0;
            for (f, a) in forces.iter().zip(ages.iter().cycle()) {
                let o = r.step(1e-3, *f, *a, true);
                prop_assert!(o.force_n.abs() <= cfg.limit_n);
                prop_assert!((o.force_n - prev).abs() <= cfg.rate_n_per_s * 1e-3 + 1e-12);
                prev = o.force_n;
            }
        }
    }
}
