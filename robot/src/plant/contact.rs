//! Contact with the test ball (Hunt–Crossley) and the 6-axis force sensor (ATI Omega160).

use rand::Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, finite, non_negative, positive};

use super::sensors;
use crate::hydraulics::Environment;

/// A test ball at `surface_m` along the axis: the piston (with the sensor and tool) touches
/// it when `x > surface_m`.
///
/// Hunt–Crossley: `F = kb·δ^n + cb·δ^n·δ'` with penetration `δ = x − surface`, never
/// pulling (`F ≥ 0`). The damping term makes squeeze and release differ: the force while
/// squeezing (δ' > 0) lies above the force while releasing at the same penetration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// Position of the ball's surface along the stroke \[m\].
    pub surface_m: f64,
    /// Stiffness kb [N/m^n].
    #[serde(default = "default_kb")]
    pub stiffness_n_per_m_pow: f64,
    /// Exponent n [-] (1.5 for a Hertzian sphere).
    #[serde(default = "default_n")]
    pub exponent: f64,
    /// Damping cb [N·s/m^(n+1)].
    #[serde(default = "default_cb")]
    pub damping_n_s_per_m_pow: f64,
}

fn default_kb() -> f64 {
    25_000.0
}
fn default_n() -> f64 {
    1.5
}
fn default_cb() -> f64 {
    75_000.0
}

impl Validate for ContactParams {
    fn validate(&self) -> Result<(), Invalid> {
        finite("surface_m", self.surface_m)?;
        positive("stiffness_n_per_m_pow", self.stiffness_n_per_m_pow)?;
        if !(1.0..=3.0).contains(&self.exponent) {
            return Err(Invalid::new(
                "exponent",
                format!("must be in [1, 3], got {}", self.exponent),
            ));
        }
        non_negative("damping_n_s_per_m_pow", self.damping_n_s_per_m_pow)
    }
}

/// The Hunt–Crossley contact as an [`Environment`] of the hydraulic model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HuntCrossley(pub ContactParams);

impl HuntCrossley {
    /// Contact force \[N\] at position `x_m` and velocity `v_mps` (positive: compression).
    #[inline(always)]
    pub fn force_n(&self, x_m: f64, v_mps: f64) -> f64 {
        let delta = x_m - self.0.surface_m;
        if delta <= 0.0 {
            return 0.0;
        }
        let dn = delta.powf(self.0.exponent);
        (self.0.stiffness_n_per_m_pow * dn + self.0.damping_n_s_per_m_pow * dn * v_mps).max(0.0)
    }
}

impl Environment for HuntCrossley {
    #[inline(always)]
    fn force_n(&self, x_m: f64, v_mps: f64) -> f64 {
        HuntCrossley::force_n(self, x_m, v_mps)
    }
}

/// An optional contact: free space when `None`.
impl Environment for Option<HuntCrossley> {
    #[inline(always)]
    fn force_n(&self, x_m: f64, v_mps: f64) -> f64 {
        match self {
            Some(c) => c.force_n(x_m, v_mps),
            None => 0.0,
        }
    }
}

/// The force sensor along the axis (ATI Omega160 IP60: ±2500 N in Fx, Fy).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ForceSensorParams {
    /// Sensing range: readings are clipped to ±range and flagged \[N\].
    pub range_n: f64,
    /// Resolution \[N\].
    pub resolution_n: f64,
    /// Noise, one standard deviation \[N\].
    pub noise_n: f64,
}

impl Default for ForceSensorParams {
    fn default() -> Self {
        Self {
            range_n: 2500.0,
            resolution_n: 0.5,
            noise_n: 0.25,
        }
    }
}

impl ForceSensorParams {
    /// A perfect sensor with the same range.
    pub fn ideal() -> Self {
        Self {
            range_n: 2500.0,
            resolution_n: 0.0,
            noise_n: 0.0,
        }
    }

    /// Reads true force `force_n`: (reading, saturated).
    pub fn read<R: Rng + ?Sized>(&self, rng: &mut R, force_n: f64) -> (f64, bool) {
        let v = sensors::read(rng, force_n, self.noise_n, self.resolution_n);
        if v.abs() >= self.range_n {
            (v.clamp(-self.range_n, self.range_n), true)
        } else {
            (v, false)
        }
    }
}

impl Validate for ForceSensorParams {
    fn validate(&self) -> Result<(), Invalid> {
        positive("range_n", self.range_n)?;
        non_negative("resolution_n", self.resolution_n)?;
        non_negative("noise_n", self.noise_n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn ball() -> HuntCrossley {
        HuntCrossley(ContactParams {
            surface_m: 0.5,
            stiffness_n_per_m_pow: default_kb(),
            exponent: default_n(),
            damping_n_s_per_m_pow: default_cb(),
        })
    }

    #[test]
    fn no_force_before_touching_and_never_pulling() {
        let b = ball();
        assert_eq!(b.force_n(0.49, 1.0), 0.0);
        assert_eq!(
            b.force_n(0.52, -10.0),
            0.0,
            "fast release separates, no pull"
        );
        let f = b.force_n(0.54, 0.0);
        assert!((f - 25_000.0 * 0.04f64.powf(1.5)).abs() < 1e-9);
    }

    #[test]
    fn squeeze_above_release() {
        let b = ball();
        assert!(b.force_n(0.52, 0.01) > b.force_n(0.52, -0.01));
    }

    #[test]
    fn sensor_saturates_and_flags() {
        let s = ForceSensorParams::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (v, sat) = s.read(&mut rng, 3000.0);
        assert!(sat && v == 2500.0);
        let (v, sat) = s.read(&mut rng, 100.0);
        assert!(!sat && (v - 100.0).abs() < 3.0);
    }
}
