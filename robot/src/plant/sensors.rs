//! Sensor models of the emulated rig: resolution (quantisation) and Gaussian noise.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, non_negative};

/// Noise (one standard deviation) and resolution of each rig sensor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    /// Displacement transducer resolution \[m\].
    pub x_resolution_m: f64,
    /// Displacement transducer noise \[m\].
    pub x_noise_m: f64,
    /// Velocity estimate noise [m/s].
    pub v_noise_mps: f64,
    /// Pressure transducer resolution \[Pa\].
    pub p_resolution_pa: f64,
    /// Pressure transducer noise \[Pa\].
    pub p_noise_pa: f64,
    /// Spool LVDT noise \[V\].
    pub us_noise_v: f64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            x_resolution_m: 1e-6,
            x_noise_m: 2e-6,
            v_noise_mps: 1e-3,
            p_resolution_pa: 1e3,
            p_noise_pa: 2e4,
            us_noise_v: 0.01,
        }
    }
}

impl SensorParams {
    /// Perfect sensors (the nominal plant of validation runs).
    pub fn ideal() -> Self {
        Self {
            x_resolution_m: 0.0,
            x_noise_m: 0.0,
            v_noise_mps: 0.0,
            p_resolution_pa: 0.0,
            p_noise_pa: 0.0,
            us_noise_v: 0.0,
        }
    }
}

impl Validate for SensorParams {
    fn validate(&self) -> Result<(), Invalid> {
        non_negative("x_resolution_m", self.x_resolution_m)?;
        non_negative("x_noise_m", self.x_noise_m)?;
        non_negative("v_noise_mps", self.v_noise_mps)?;
        non_negative("p_resolution_pa", self.p_resolution_pa)?;
        non_negative("p_noise_pa", self.p_noise_pa)?;
        non_negative("us_noise_v", self.us_noise_v)
    }
}

/// `value + noise`, quantised to `resolution` (0 means none).
pub fn read<R: Rng + ?Sized>(rng: &mut R, value: f64, noise_sd: f64, resolution: f64) -> f64 {
    let noisy = if noise_sd > 0.0 {
        let n: f64 = rng.sample(StandardNormal);
        value + noise_sd * n
    } else {
        value
    };
    quantise(noisy, resolution)
}

/// Rounds `value` to the nearest multiple of `resolution` (0 means none).
pub fn quantise(value: f64, resolution: f64) -> f64 {
    if resolution > 0.0 {
        (value / resolution).round() * resolution
    } else {
        value
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn quantises_and_adds_noise_of_the_right_size() {
        assert!((quantise(1.23456e-3, 1e-6) - 1.235e-3).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| read(&mut rng, 0.5, 2e-6, 0.0)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - 0.5).abs() < 1e-7);
        assert!((sd - 2e-6).abs() < 0.1e-6, "{sd}");
    }
}
