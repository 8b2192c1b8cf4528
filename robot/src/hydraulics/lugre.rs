//! LuGre friction (eqs. 8–10).

use super::fastmath::Exp2Table;
use super::params::FrictionParams;

/// Precomputed LuGre constants.
///
/// `Ff = σ0·z + σ1·z' + kv·v`, `z' = v − |v|·z/g(v)`, `g(v) = (Fc + (Fs − Fc)·exp(−(v/vs)²))/σ0`.
/// A disabled friction model (for validation runs) gives `Ff = 0` and `z' = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LuGre {
    pub(super) enabled: bool,
    pub(super) fc_n: f64,
    pub(super) dfs_n: f64,
    pub(super) kv: f64,
    /// −128/(vs²·ln2): exp(−(v/vs)²) = 2^(v²·this/128).
    pub(super) n128_per_v2: f64,
    pub(super) exp2: Exp2Table,
    pub(super) sigma0: f64,
    pub(super) sigma1: f64,
    pub(super) sigma1_plus_kv: f64,
}

/// Friction force and bristle rate at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionEval {
    /// Friction force Ff, opposing motion \[N\].
    pub force_n: f64,
    /// Bristle deflection rate z' [m/s].
    pub z_rate_mps: f64,
}

/// The friction regrouped for the motion equation: with `q = bristle_n_mps / stribeck_n`
/// (the part of `z'` waiting on the Stribeck curve), `z' = v − q` and
/// `Ff = linear_n − sigma1_n_s_per_m·q`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionSplit {
    /// σ0·z + (σ1 + kv)·v \[N\].
    pub linear_n: f64,
    /// |v|·z·σ0 [N·m/s].
    pub bristle_n_mps: f64,
    /// The Stribeck curve σ0·g(v) \[N\].
    pub stribeck_n: f64,
    /// σ1 [N·s/m].
    pub sigma1_n_s_per_m: f64,
}

impl LuGre {
    /// From the parameter file; `enabled = false` turns friction off entirely.
    pub fn new(p: &FrictionParams, enabled: bool) -> Self {
        Self {
            enabled,
            fc_n: p.fc_n,
            dfs_n: p.fs_n - p.fc_n,
            kv: p.kv_n_s_per_m,
            n128_per_v2: -128.0 / (p.vs_mps * p.vs_mps * std::f64::consts::LN_2),
            exp2: Exp2Table::new(),
            sigma0: p.sigma0_n_per_m,
            sigma1: p.sigma1_n_s_per_m,
            sigma1_plus_kv: p.sigma1_n_s_per_m + p.kv_n_s_per_m,
        }
    }

    /// Whether friction acts.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The Stribeck curve σ0·g(v) \[N\].
    #[inline(always)]
    pub fn stribeck_n(&self, v_mps: f64) -> f64 {
        self.fc_n
            + self
                .exp2
                .mul_exp2_n128(self.dfs_n, v_mps * v_mps * self.n128_per_v2)
    }

    /// Friction and bristle rate at velocity `v_mps` and bristle state `z_m`.
    #[inline(always)]
    pub fn eval(&self, v_mps: f64, z_m: f64) -> FrictionEval {
        if !self.enabled {
            return FrictionEval {
                force_n: 0.0,
                z_rate_mps: 0.0,
            };
        }
        // |v|·z/g(v) = |v|·z·σ0/stribeck(v); stribeck >= min(Fc, Fs) > 0 (validated).
        let z_rate = v_mps - v_mps.abs() * z_m * self.sigma0 / self.stribeck_n(v_mps);
        FrictionEval {
            force_n: self.sigma0 * z_m + self.sigma1 * z_rate + self.kv * v_mps,
            z_rate_mps: z_rate,
        }
    }

    /// The friction at velocity `v_mps` and bristle state `z_m` as [`FrictionSplit`]; `None`
    /// when friction is off.
    #[inline(always)]
    pub fn split(&self, v_mps: f64, z_m: f64) -> Option<FrictionSplit> {
        if !self.enabled {
            return None;
        }
        Some(FrictionSplit {
            linear_n: self.sigma0 * z_m + self.sigma1_plus_kv * v_mps,
            bristle_n_mps: v_mps.abs() * z_m * self.sigma0,
            stribeck_n: self.stribeck_n(v_mps),
            sigma1_n_s_per_m: self.sigma1,
        })
    }

    /// The steady-state friction at constant velocity (bristles at rest): the Stribeck
    /// curve plus the viscous term \[N\].
    pub fn steady_force_n(&self, v_mps: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        self.stribeck_n(v_mps).copysign(v_mps) + self.kv * v_mps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steady_state_bristles_give_the_stribeck_curve() {
        let f = LuGre::new(&FrictionParams::default(), true);
        for v in [-1.0, -0.1, 0.05, 0.3, 1.2] {
            let z_ss = f.stribeck_n(v) / 1521.0 * f64::signum(v);
            let e = f.eval(v, z_ss);
            assert!(e.z_rate_mps.abs() < 1e-12);
            assert!((e.force_n - f.steady_force_n(v)).abs() < 1e-9);
        }
        // Static friction near zero velocity, Coulomb at high velocity.
        assert!((f.stribeck_n(0.0) - 2921.0).abs() < 1e-9);
        assert!((f.stribeck_n(2.0) - 74.81).abs() < 1e-3);
    }

    #[test]
    fn disabled_friction_is_zero() {
        let f = LuGre::new(&FrictionParams::default(), false);
        assert_eq!(f.eval(1.0, 0.3).force_n, 0.0);
        assert_eq!(f.steady_force_n(1.0), 0.0);
    }
}
